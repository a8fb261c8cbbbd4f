//! Writing the synthetic world as a VMRD-layout dataset (what `sketchgrasp world generate` does).
//!
//! Besides VMRD's folders it writes `DepthImages/<id>.png` (16-bit, millimetres, 0 = no reading),
//! `Masks/<id>.png` (8-bit instance mask, value = VMRD object index), `Cameras/<id>.json`
//! (intrinsics and camera pose), `sketches/<split>/<category>.ndjson` (QuickDraw simplified: the
//! human sketches' train / validation / testA / testB, and generated `synthetic-train`,
//! `synthetic-testA`, `synthetic-testB`) and `dataset.json` (the parameters). Everything is a pure function of the parameters: the same seed
//! gives the same bytes.

use crate::human::{human_sketches, HumanSplit};
use crate::noise::mix64;
use crate::sketches::{sketch_key_id, write_quickdraw_ndjson, QuickDrawRecord};
use crate::vmrd::{format_annotation, format_grasps, VmrdAnnotation, VmrdGrasp, VmrdObject};
use crate::{generate_sketch, CameraPose, Category, Intrinsics, Scene, SceneConfig, SketchSplit};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Parameters of a generated dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetConfig {
    pub scenes: usize,
    pub seed: u64,
    pub scene: SceneConfig,
    /// Share of scenes (the last ones) listed in `ImageSets/Main/test.txt`; the rest are trainval.
    pub test_fraction: f32,
    /// Sketches per category in train, testA, testB.
    pub sketches: [usize; 3],
}

impl Default for DatasetConfig {
    fn default() -> Self {
        Self {
            scenes: 100,
            seed: 0,
            scene: SceneConfig::default(),
            test_fraction: 0.2,
            sketches: [100, 20, 20],
        }
    }
}

/// The per-image camera file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraFile {
    pub intrinsics: Intrinsics,
    pub camera: CameraPose,
    /// `t_table_from_camera`, row-major, millimetres.
    pub t_table_from_camera: [[f32; 4]; 4],
}

/// The image id of scene `i`.
pub fn image_id(i: usize) -> String {
    format!("{i:06}")
}

/// The seed of scene `i` of a dataset.
pub fn scene_seed(dataset_seed: u64, i: usize) -> u64 {
    mix64(dataset_seed ^ mix64(i as u64))
}

#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error(transparent)]
    Scene(#[from] crate::SceneError),
    #[error("invalid dataset config: {0}")]
    Invalid(String),
}

fn io<E: std::fmt::Display>(path: &Path) -> impl FnOnce(E) -> WriteError + '_ {
    move |e| WriteError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    std::fs::write(path, bytes).map_err(io(path))
}

/// VMRD annotation and grasp lines of a scene (object index = mask value = instance + 1).
pub fn scene_annotations(scene: &Scene, id: &str) -> (VmrdAnnotation, Vec<VmrdGrasp>) {
    let mut objects = Vec::new();
    let mut grasps = Vec::new();
    for (i, inst) in scene.instances.iter().enumerate() {
        let index = (i + 1) as u32;
        objects.push(VmrdObject {
            name: inst.category.name().to_string(),
            index,
            bbox: inst.bbox,
        });
        grasps.extend(inst.grasps.iter().map(|&grasp| VmrdGrasp {
            grasp,
            object_index: index,
        }));
    }
    (
        VmrdAnnotation {
            filename: format!("{id}.jpg"),
            width: scene.width,
            height: scene.height,
            objects,
        },
        grasps,
    )
}

/// Writes one scene's files.
pub fn write_scene(root: &Path, id: &str, scene: &Scene) -> Result<(), WriteError> {
    let (w, h) = (scene.width, scene.height);
    let p = root.join("JPEGImages").join(format!("{id}.jpg"));
    let mut jpg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpg, 95)
        .encode(&scene.rgb, w, h, image::ExtendedColorType::Rgb8)
        .map_err(io(&p))?;
    write(&p, &jpg)?;
    let p = root.join("DepthImages").join(format!("{id}.png"));
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w, h, scene.depth_mm.clone())
        .ok_or_else(|| WriteError::Invalid("depth buffer size".into()))?
        .save(&p)
        .map_err(io(&p))?;
    let p = root.join("Masks").join(format!("{id}.png"));
    image::GrayImage::from_raw(w, h, scene.instance_mask.clone())
        .ok_or_else(|| WriteError::Invalid("mask buffer size".into()))?
        .save(&p)
        .map_err(io(&p))?;
    let (ann, grasps) = scene_annotations(scene, id);
    write(
        &root.join("Annotations").join(format!("{id}.xml")),
        format_annotation(&ann).as_bytes(),
    )?;
    write(
        &root.join("Grasps").join(format!("{id}.txt")),
        format_grasps(&grasps).as_bytes(),
    )?;
    let cam = CameraFile {
        intrinsics: scene.intrinsics,
        camera: scene.camera,
        t_table_from_camera: scene.camera.t_table_from_camera(),
    };
    let json =
        serde_json::to_string_pretty(&cam).map_err(|e| WriteError::Invalid(e.to_string()))?;
    write(
        &root.join("Cameras").join(format!("{id}.json")),
        json.as_bytes(),
    )
}

fn write_records(dir: &Path, c: Category, records: &[QuickDrawRecord]) -> Result<(), WriteError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let p = dir.join(format!("{}.ndjson", c.name()));
    let mut buf = Vec::new();
    write_quickdraw_ndjson(&mut buf, records).map_err(io(&p))?;
    write(&p, &buf)
}

/// Writes the sketch sets: the shipped human sketches' split as `sketches/<split>/` (train,
/// validation, testA, testB) and `counts` generated sketches per category of train, testA and
/// testB as `sketches/synthetic-<split>/`.
pub fn write_sketch_sets(root: &Path, counts: [usize; 3]) -> Result<(), WriteError> {
    for split in HumanSplit::ALL {
        let dir = root.join("sketches").join(split.name());
        for c in Category::ALL {
            let records: Vec<QuickDrawRecord> = human_sketches(c, split)
                .iter()
                .map(|s| QuickDrawRecord::new(c.name(), s.key_id.clone(), &s.strokes))
                .collect();
            write_records(&dir, c, &records)?;
        }
    }
    for (split, n) in SketchSplit::ALL.into_iter().zip(counts) {
        let dir = root
            .join("sketches")
            .join(format!("synthetic-{}", split.name()));
        for c in Category::ALL {
            let records: Vec<QuickDrawRecord> = (0..n as u64)
                .map(|i| {
                    QuickDrawRecord::new(
                        c.name(),
                        sketch_key_id(c, split, i),
                        &generate_sketch(c, split, i),
                    )
                })
                .collect();
            write_records(&dir, c, &records)?;
        }
    }
    Ok(())
}

/// Writes a whole dataset, calling `progress` after each scene.
pub fn write_dataset(
    root: &Path,
    config: &DatasetConfig,
    mut progress: impl FnMut(usize),
) -> Result<(), WriteError> {
    config.scene.validate()?;
    if config.scenes == 0 || !(0.0..=1.0).contains(&config.test_fraction) {
        return Err(WriteError::Invalid(format!(
            "need at least one scene and a test fraction in [0, 1] (got {} scenes, {})",
            config.scenes, config.test_fraction
        )));
    }
    for sub in [
        "JPEGImages",
        "DepthImages",
        "Masks",
        "Annotations",
        "Grasps",
        "Cameras",
        "ImageSets/Main",
    ] {
        let d = root.join(sub);
        std::fs::create_dir_all(&d).map_err(io(&d))?;
    }
    let n_test =
        ((config.scenes as f32 * config.test_fraction).round() as usize).min(config.scenes);
    let mut trainval = String::new();
    let mut test = String::new();
    for i in 0..config.scenes {
        let id = image_id(i);
        let scene = Scene::generate(&config.scene, scene_seed(config.seed, i))?;
        write_scene(root, &id, &scene)?;
        let list = if i >= config.scenes - n_test {
            &mut test
        } else {
            &mut trainval
        };
        list.push_str(&id);
        list.push('\n');
        progress(i + 1);
    }
    write(
        &root.join("ImageSets/Main/trainval.txt"),
        trainval.as_bytes(),
    )?;
    write(&root.join("ImageSets/Main/test.txt"), test.as_bytes())?;
    write_sketch_sets(root, config.sketches)?;
    let json =
        serde_json::to_string_pretty(config).map_err(|e| WriteError::Invalid(e.to_string()))?;
    write(&root.join("dataset.json"), json.as_bytes())
}
