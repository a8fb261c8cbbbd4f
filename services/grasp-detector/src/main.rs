fn main() -> std::process::ExitCode {
    sketchgrasp_service_runtime::service_main("grasp-detector", sketchgrasp_grasp_detector::run)
}
