fn main() -> std::process::ExitCode {
    sketchgrasp_service_runtime::service_main("sketch-source", sketchgrasp_sketch_source::run)
}
