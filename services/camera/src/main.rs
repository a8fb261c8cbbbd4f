fn main() -> std::process::ExitCode {
    sketchgrasp_service_runtime::service_main("camera", sketchgrasp_camera::run)
}
