//! Learned models (MediaPipe's face detector, face mesh and selfie segmentation, converted to
//! ONNX) run through OpenCV's dnn module.
//!
//! The ONNX files are embedded in the binary, so nothing is read or downloaded at run time and a
//! deployment cannot lose them; they are parsed once per process ([`models`]). OpenCV's `Net`
//! is `Send` but not `Sync` (a forward pass writes its internal blobs), so each model keeps a
//! small pool of parsed nets that grows to the peak concurrency, like the Haar detector.

use std::{
    fmt,
    sync::{
        Mutex, OnceLock,
        atomic::{AtomicU64, Ordering},
    },
    time::Instant,
};

use image::RgbImage;
use opencv::{
    core::{self, Mat, MatTraitConst, MatTraitConstManual, Scalar, Size, Vector},
    dnn::{self, Net},
    prelude::{NetTrait, NetTraitConst},
};

/// Why a model could not be loaded or run.
#[derive(Debug, Clone, thiserror::Error)]
pub enum DnnError {
    #[error("model {model} could not be loaded: {message}")]
    Load { model: &'static str, message: String },
    #[error("model {model} failed: {message}")]
    Run { model: &'static str, message: String },
    #[error("model {model} expects a {side}×{side} input, got {width}×{height}")]
    InputSize { model: &'static str, side: u32, width: u32, height: u32 },
}

/// Value range a model expects its RGB input scaled to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InputRange {
    /// [0, 1]
    Unit,
    /// [-1, 1]
    Signed,
}

/// Static description of one embedded model.
#[derive(Debug, Clone, Copy)]
pub struct ModelSpec {
    pub name: &'static str,
    pub onnx: &'static [u8],
    /// Square input side in pixels.
    pub side: u32,
    pub range: InputRange,
    /// Output names, in the order [`Model::run`] returns them.
    pub outputs: &'static [&'static str],
}

pub const FACE_DETECTOR: ModelSpec = ModelSpec {
    name: "face_detection_short_range",
    onnx: include_bytes!("../../models/face_detection_short_range.onnx"),
    side: 128,
    range: InputRange::Signed,
    outputs: &["regressors", "classificators"],
};

pub const FACE_MESH: ModelSpec = ModelSpec {
    name: "face_landmark",
    onnx: include_bytes!("../../models/face_landmark.onnx"),
    side: 192,
    range: InputRange::Unit,
    outputs: &["conv2d_21", "conv2d_31"],
};

pub const SEGMENTER: ModelSpec = ModelSpec {
    name: "selfie_segmentation",
    onnx: include_bytes!("../../models/selfie_segmentation.onnx"),
    side: 256,
    range: InputRange::Unit,
    outputs: &["activation_10"],
};

/// One model with its pool of parsed nets.
pub struct Model {
    spec: ModelSpec,
    pool: Mutex<Vec<Net>>,
    /// Forward passes run so far (what one photo costs is the difference around it).
    runs: AtomicU64,
}

impl fmt::Debug for Model {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Model").field("name", &self.spec.name).finish_non_exhaustive()
    }
}

impl Model {
    /// Parses the embedded ONNX once (the first net of the pool).
    pub fn load(spec: ModelSpec) -> Result<Self, DnnError> {
        let first = parse(&spec)?;
        Ok(Self { spec, pool: Mutex::new(vec![first]), runs: AtomicU64::new(0) })
    }

    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// Forward passes run by this model since it was loaded.
    pub fn runs(&self) -> u64 {
        self.runs.load(Ordering::Relaxed)
    }

    /// Runs the model on an RGB image of exactly its input size; returns each output flattened
    /// (TFLite's NHWC order), in the order of `spec.outputs`.
    pub fn run(&self, rgb: &RgbImage) -> Result<Vec<Vec<f32>>, DnnError> {
        let spec = &self.spec;
        if rgb.width() != spec.side || rgb.height() != spec.side {
            return Err(DnnError::InputSize {
                model: spec.name,
                side: spec.side,
                width: rgb.width(),
                height: rgb.height(),
            });
        }
        let run_err = |e: opencv::Error| DnnError::Run { model: spec.name, message: e.message };
        let side = spec.side as i32;
        let flat = Mat::from_slice(rgb.as_raw()).map_err(run_err)?;
        let img = flat.reshape(3, side).map_err(run_err)?;
        let (scale, mean) = match spec.range {
            InputRange::Unit => (1.0 / 255.0, 0.0),
            InputRange::Signed => (1.0 / 127.5, 127.5),
        };
        let blob = dnn::blob_from_image(
            &img,
            scale,
            Size::new(side, side),
            Scalar::all(mean),
            false,
            false,
            core::CV_32F,
        )
        .map_err(run_err)?;

        let pooled = self.pool.lock().unwrap_or_else(|p| p.into_inner()).pop();
        let mut net = match pooled {
            Some(n) => n,
            None => parse(spec)?,
        };
        self.runs.fetch_add(1, Ordering::Relaxed);
        let out = forward(&mut net, &blob, spec.outputs).map_err(run_err);
        self.pool.lock().unwrap_or_else(|p| p.into_inner()).push(net);
        out
    }
}

fn parse(spec: &ModelSpec) -> Result<Net, DnnError> {
    let load_err = |e: opencv::Error| DnnError::Load { model: spec.name, message: e.message };
    let buf = Vector::<u8>::from_slice(spec.onnx);
    let mut net = dnn::read_net_from_onnx_buffer(&buf).map_err(load_err)?;
    net.set_preferable_backend(dnn::DNN_BACKEND_OPENCV).map_err(load_err)?;
    net.set_preferable_target(dnn::DNN_TARGET_CPU).map_err(load_err)?;
    if net.empty().map_err(load_err)? {
        return Err(DnnError::Load { model: spec.name, message: "empty network".into() });
    }
    Ok(net)
}

fn forward(net: &mut Net, blob: &Mat, names: &[&str]) -> opencv::Result<Vec<Vec<f32>>> {
    net.set_input(blob, "", 1.0, Scalar::default())?;
    let mut outs = Vector::<Mat>::new();
    let names: Vector<String> = names.iter().copied().collect();
    net.forward(&mut outs, &names)?;
    outs.iter()
        .map(|m| {
            let m = if m.is_continuous() { m } else { m.try_clone()? };
            Ok(m.data_typed::<f32>()?.to_vec())
        })
        .collect()
}

/// The three models the learned face stage and the local sketch use.
#[derive(Debug)]
pub struct Models {
    pub detector: Model,
    pub mesh: Model,
    pub segmenter: Model,
    /// Time the first load took (start-up cost).
    pub load_ms: f64,
}

impl Models {
    /// Parses all three (no caching; [`models`] keeps one set per process).
    pub fn load() -> Result<Self, DnnError> {
        let t = Instant::now();
        let detector = Model::load(FACE_DETECTOR)?;
        let mesh = Model::load(FACE_MESH)?;
        let segmenter = Model::load(SEGMENTER)?;
        let load_ms = t.elapsed().as_secs_f64() * 1e3;
        tracing::info!(load_ms, "face models loaded");
        Ok(Self { detector, mesh, segmenter, load_ms })
    }
}

/// The process-wide models, parsed on first use.
pub fn models() -> Result<&'static Models, DnnError> {
    static MODELS: OnceLock<Result<Models, DnnError>> = OnceLock::new();
    MODELS.get_or_init(Models::load).as_ref().map_err(Clone::clone)
}
