//! The recorder as its own process; `sketchgrasp record` runs the same code.

fn main() -> std::process::ExitCode {
    sketchgrasp_service_runtime::service_main("recorder", |args: sketchgrasp_recorder::Args| {
        for f in sketchgrasp_recorder::run(&args)? {
            println!("[recorder] wrote {}", f.display());
        }
        Ok(())
    })
}
