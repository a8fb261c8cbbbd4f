use clap::Parser;

fn main() -> std::process::ExitCode {
    match sketchgrasp_recorder::run(&sketchgrasp_recorder::Args::parse()) {
        Ok(files) => {
            for f in files {
                println!("[recorder] wrote {}", f.display());
            }
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("[recorder] error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
