fn main() -> std::process::ExitCode {
    sketchgrasp_service_runtime::service_main("station", sketchgrasp_station::run)
}
