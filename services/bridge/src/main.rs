fn main() -> std::process::ExitCode {
    sketchgrasp_service_runtime::service_main("bridge", sketchgrasp_bridge::run)
}
