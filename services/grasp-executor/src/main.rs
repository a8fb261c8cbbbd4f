fn main() -> std::process::ExitCode {
    sketchgrasp_service_runtime::service_main("grasp-executor", sketchgrasp_grasp_executor::run)
}
