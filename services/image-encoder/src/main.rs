fn main() -> std::process::ExitCode {
    sketchgrasp_service_runtime::service_main("image-encoder", sketchgrasp_image_encoder::run)
}
