fn main() -> std::process::ExitCode {
    sketchgrasp_service_runtime::service_main("sketch-encoder", sketchgrasp_sketch_encoder::run)
}
