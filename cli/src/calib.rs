//! `sketchgrasp calib check FILE [--json]`: reads a camera calibration file (ROS `camera_info`
//! YAML or OpenCV FileStorage YAML), checks it, and prints what was read and the pinhole
//! intrinsics the camera would publish with it at 640×480 and 320×240. A bad file is an error
//! that names the file and the key.

use std::path::PathBuf;

use serde_json::json;
use sketchgrasp_camera::calib::{self, CalibFormat, Calibration};

#[derive(clap::Subcommand)]
pub enum Command {
    /// Read and check a calibration file; print it and the intrinsics it gives.
    Check(CheckArgs),
}

#[derive(clap::Args)]
pub struct CheckArgs {
    /// The calibration file: ROS camera_info YAML or OpenCV FileStorage YAML (told apart by
    /// the content).
    file: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// The frame sizes whose intrinsics are printed.
const SIZES: [(u32, u32); 2] = [(640, 480), (320, 240)];

pub fn run(cmd: Command) -> anyhow::Result<()> {
    match cmd {
        Command::Check(args) => {
            let cal = calib::load(&args.file)?;
            if args.json {
                println!("{}", report_json(&args.file, &cal));
            } else {
                print!("{}", report_text(&args.file, &cal));
            }
            Ok(())
        }
    }
}

fn report_text(file: &std::path::Path, cal: &Calibration) -> String {
    let coefficients: Vec<String> = cal.distortion.iter().map(|d| d.to_string()).collect();
    let mut out = format!(
        "file:        {}\n\
         format:      {}\n\
         camera name: {}\n\
         image size:  {}×{}\n\
         fx fy:       {} {}\n\
         cx cy:       {} {}\n\
         distortion:  {} [{}] (read, not applied: frames are used as they come)\n",
        file.display(),
        cal.format.name(),
        cal.camera_name.as_deref().unwrap_or("(none)"),
        cal.width,
        cal.height,
        cal.fx,
        cal.fy,
        cal.cx,
        cal.cy,
        if cal.distortion_model.is_empty() {
            "(unnamed)"
        } else {
            &cal.distortion_model
        },
        coefficients.join(", "),
    );
    for (w, h) in SIZES {
        let k = cal.intrinsics_at(w, h);
        out += &format!(
            "at {w}×{h}:  fx {:.3}  fy {:.3}  cx {:.3}  cy {:.3}\n",
            k.fx, k.fy, k.cx, k.cy
        );
    }
    out
}

fn report_json(file: &std::path::Path, cal: &Calibration) -> serde_json::Value {
    let intrinsics: Vec<_> = SIZES
        .iter()
        .map(|&(width, height)| {
            let k = cal.intrinsics_at(width, height);
            json!({"width": width, "height": height, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy})
        })
        .collect();
    json!({
        "file": file.display().to_string(),
        "format": match cal.format {
            CalibFormat::Ros => "ros",
            CalibFormat::OpenCv => "opencv",
        },
        "camera_name": cal.camera_name,
        "width": cal.width,
        "height": cal.height,
        "fx": cal.fx,
        "fy": cal.fy,
        "cx": cal.cx,
        "cy": cal.cy,
        "distortion_model": cal.distortion_model,
        "distortion": cal.distortion,
        "distortion_applied": false,
        "intrinsics": intrinsics,
    })
}
