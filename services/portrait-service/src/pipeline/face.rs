//! Largest-face detection, square margin crop and CLAHE, as in the paper's "Live Face Detection"
//! stage: a learned detector (BlazeFace, [`LearnedFaceDetector`], the default) or the paper's
//! OpenCV Haar cascade ([`HaarFaceDetector`], kept for comparison).
//!
//! The Haar path:
//! Speed comes from bounding the search to what a selfie or kiosk frame holds: a face spans at
//! least `min_face_fraction` of the shorter side, so the frame is shrunk until that smallest face
//! is about the cascade's own 24 px window and `detectMultiScale` runs with matching min/max
//! sizes. Only when that finds nothing does a slower pass look for smaller faces, and only to tell
//! "face too small" from "no face" for the visitor.

use crate::model::ErrorCode;
use std::{fmt, path::PathBuf, sync::Mutex};

use image::GrayImage;
use opencv::{
    core::{self, Mat, MatTraitConst, Rect, Size, Vector},
    imgproc,
    objdetect::{CascadeClassifier, CascadeClassifierTrait, CascadeClassifierTraitConst},
    prelude::{CLAHETrait, FileStorageTraitConst},
};

use super::decode::{
    DecodeLimits, DecodedImage, ImageError, MIN_FACE_PX, decode_image, gray_as_mat, mat_to_gray,
};
use super::dnn::{Models, models};
use super::landmarks::{
    Detection, SearchConfig,
    blazeface::{merge, search_tiles},
    mesh, search,
};

/// Tuning of the face stage.
#[derive(Debug, Clone)]
pub struct FaceConfig {
    /// Haar cascade XML (OpenCV's frontal-face cascade by default).
    pub cascade_path: PathBuf,
    /// Fraction of the face box added on each side of the crop (clamped to the image).
    pub margin: f64,
    /// A face whose box is smaller than this fraction of the image's shorter side is refused.
    pub min_face_fraction: f64,
    /// And one smaller than this many original pixels, whatever the photo's size: from a
    /// thumbnail's face of 19 px the sketch is noise (a 23 px face already loses the glasses).
    pub min_face_px: u32,
    /// Largest face box searched, as a fraction of the shorter side.
    pub max_face_fraction: f64,
    /// Side of the square output crop in pixels.
    pub crop_size: u32,
    /// CLAHE clip limit and tile grid (tiles per side).
    pub clahe_clip: f64,
    pub clahe_tiles: i32,
    /// Coarse pass: pyramid step and neighbours on the shrunk frame. A big step and a single
    /// neighbour find every plausible face cheaply; the fine pass removes false ones.
    pub coarse_scale_factor: f64,
    pub coarse_min_neighbors: i32,
    /// At most this many coarse candidates (largest first) are verified.
    pub max_candidates: usize,
    /// Fine pass: each candidate is re-detected with the face scaled to about this size, with
    /// OpenCV's usual step and neighbours.
    pub refine_face_px: f64,
    pub scale_factor: f64,
    pub min_neighbors: i32,
    /// Side in pixels the smallest accepted face is shrunk to for the coarse pass (the
    /// cascade's own window is 24 px).
    pub detect_face_px: f64,
    /// Learned detector: crop margin (share of the face box on each side) and how far the crop
    /// is moved up (share of the face), so the hair and the shoulders' start fit in the crop
    /// the sketch draws.
    pub learned_margin: f64,
    pub learned_lift: f64,
}

impl FaceConfig {
    /// The least face side (original pixels) accepted in a photo whose shorter side is
    /// `short_side`.
    pub fn min_face_px_for(&self, short_side: u32) -> u32 {
        ((self.min_face_fraction * f64::from(short_side)).ceil() as u32).max(self.min_face_px)
    }
}

impl Default for FaceConfig {
    fn default() -> Self {
        Self {
            cascade_path: PathBuf::from(
                "/usr/share/opencv4/haarcascades/haarcascade_frontalface_default.xml",
            ),
            margin: 0.3,
            min_face_fraction: 0.15,
            min_face_px: MIN_FACE_PX,
            max_face_fraction: 1.0,
            crop_size: 512,
            clahe_clip: 2.0,
            clahe_tiles: 8,
            coarse_scale_factor: 1.25,
            coarse_min_neighbors: 1,
            max_candidates: 8,
            refine_face_px: 40.0,
            scale_factor: 1.1,
            min_neighbors: 3,
            detect_face_px: 24.0,
            learned_margin: 0.45,
            learned_lift: 0.1,
        }
    }
}

/// An axis-aligned box in original-image pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FaceBox {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

impl FaceBox {
    /// Intersection over union with another box.
    pub fn iou(&self, other: &FaceBox) -> f64 {
        let x0 = self.x.max(other.x);
        let y0 = self.y.max(other.y);
        let x1 = (self.x + self.width).min(other.x + other.width);
        let y1 = (self.y + self.height).min(other.y + other.height);
        let inter = f64::from(x1.saturating_sub(x0)) * f64::from(y1.saturating_sub(y0));
        let union = self.area() + other.area() - inter;
        if union <= 0.0 { 0.0 } else { inter / union }
    }

    pub fn area(&self) -> f64 {
        f64::from(self.width) * f64::from(self.height)
    }
}

/// The chosen face: its enhanced square crop and where it came from.
#[derive(Clone)]
pub struct Face {
    /// CLAHE-equalised, margin-cropped, `crop_size` square.
    pub crop: GrayImage,
    /// Detected face box (original px).
    pub face_box: FaceBox,
    /// Region the crop was cut from (original px).
    pub crop_box: FaceBox,
    /// Original image size after EXIF orientation.
    pub image_width: u32,
    pub image_height: u32,
    /// Faces the detector found (the largest is used); faces much smaller than the largest are
    /// counted from the coarse pass when it was confident, without verification.
    pub faces_found: usize,
}

impl fmt::Debug for Face {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Face")
            .field("crop", &format_args!("{}×{}", self.crop.width(), self.crop.height()))
            .field("face_box", &self.face_box)
            .field("crop_box", &self.crop_box)
            .field("image_width", &self.image_width)
            .field("image_height", &self.image_height)
            .field("faces_found", &self.faces_found)
            .finish()
    }
}

/// Why no usable face came out of a photo.
#[derive(Debug, thiserror::Error)]
pub enum FaceError {
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error(
        "We couldn't find a face in this photo. Face the camera in good light, with your whole face in the picture, and try again."
    )]
    NoFace,
    #[error(
        "Your face is too small in this photo (about {face_px} px, we need at least {min_px} px). Move closer to the camera so your face fills more of the picture, and send the photo at full size."
    )]
    FaceTooSmall { face_px: u32, min_px: u32 },
    #[error("The face detector is not available: {0}")]
    Cascade(String),
    #[error("The face detector is not available: {0}")]
    Model(#[from] crate::pipeline::dnn::DnnError),
    #[error("Face detection failed: {0}")]
    Opencv(String),
}

impl FaceError {
    /// Stable machine-readable code for API error bodies.
    pub fn code(&self) -> &'static str {
        self.error_code().as_str()
    }

    /// The code as the typed [`ErrorCode`].
    pub fn error_code(&self) -> ErrorCode {
        match self {
            FaceError::Image(e) => e.error_code(),
            FaceError::NoFace => ErrorCode::NoFace,
            FaceError::FaceTooSmall { .. } => ErrorCode::FaceTooSmall,
            FaceError::Cascade(_) | FaceError::Model(_) => ErrorCode::FaceDetectorUnavailable,
            FaceError::Opencv(_) => ErrorCode::FaceDetectionFailed,
        }
    }
}

impl From<opencv::Error> for FaceError {
    fn from(e: opencv::Error) -> Self {
        FaceError::Opencv(e.message)
    }
}

/// Finds the face to draw in a decoded photo.
pub trait FaceDetector: Send + Sync {
    fn detect(&self, image: &DecodedImage) -> Result<Face, FaceError>;
}

/// Decodes an upload and detects its largest face.
pub fn detect_face(
    bytes: &[u8],
    limits: &DecodeLimits,
    detector: &dyn FaceDetector,
) -> Result<Face, FaceError> {
    let decoded = decode_image(bytes, limits)?;
    detector.detect(&decoded)
}

/// Haar-cascade detector, shareable across threads.
///
/// OpenCV's `CascadeClassifier` is `Send` but not `Sync` (detection mutates internal buffers),
/// so each concurrent caller borrows one from a small pool; the pool grows to the peak
/// concurrency, each new classifier parsed from the XML read once at construction.
pub struct HaarFaceDetector {
    cfg: FaceConfig,
    cascade_xml: String,
    pool: Mutex<Vec<CascadeClassifier>>,
}

impl fmt::Debug for HaarFaceDetector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("HaarFaceDetector").field("cfg", &self.cfg).finish_non_exhaustive()
    }
}

impl HaarFaceDetector {
    pub fn new(cfg: FaceConfig) -> Result<Self, FaceError> {
        let cascade_xml = std::fs::read_to_string(&cfg.cascade_path).map_err(|e| {
            FaceError::Cascade(format!("cannot read {}: {e}", cfg.cascade_path.display()))
        })?;
        let first = parse_cascade(&cascade_xml, &cfg)?;
        Ok(Self { cfg, cascade_xml, pool: Mutex::new(vec![first]) })
    }

    pub fn config(&self) -> &FaceConfig {
        &self.cfg
    }

    fn with_cascade<T>(
        &self,
        f: impl FnOnce(&mut CascadeClassifier) -> Result<T, FaceError>,
    ) -> Result<T, FaceError> {
        let pooled = self.pool.lock().unwrap_or_else(|p| p.into_inner()).pop();
        let mut cascade = match pooled {
            Some(c) => c,
            None => parse_cascade(&self.cascade_xml, &self.cfg)?,
        };
        let out = f(&mut cascade);
        self.pool.lock().unwrap_or_else(|p| p.into_inner()).push(cascade);
        out
    }

    /// Face boxes (original px) from the bounded search, largest first. Public for benches.
    pub fn detect_boxes(&self, image: &DecodedImage) -> Result<Vec<FaceBox>, FaceError> {
        let short = f64::from(image.gray.width().min(image.gray.height()));
        // Search a little below the acceptance bound so a borderline face is reported as too
        // small rather than not found.
        let min_face = (0.9 * self.cfg.min_face_fraction * short).max(1.0);
        let max_face = self.cfg.max_face_fraction * short;
        Ok(self.search(image, min_face, max_face)?.boxes)
    }

    /// OpenCV's usual full-frame search (scale 1.1, 3 neighbours, min 30 px) on the decoded
    /// image, largest first: the baseline the bench and tests compare against.
    pub fn detect_boxes_baseline(&self, image: &DecodedImage) -> Result<Vec<FaceBox>, FaceError> {
        let mat = gray_as_mat(&image.gray)?;
        let rects = self.with_cascade(|c| {
            let mut rects = Vector::<Rect>::new();
            c.detect_multi_scale(&mat, &mut rects, 1.1, 3, 0, Size::new(30, 30), Size::default())?;
            Ok(rects)
        })?;
        Ok(sorted_boxes(rects.iter(), 1.0 / image.scale, image))
    }

    /// Coarse-to-fine search for faces with sides in `[min_face, max_face]` gray px.
    ///
    /// Coarse: the frame shrunk so `min_face` becomes `detect_face_px`, a big pyramid step and a
    /// single neighbour — cheap and high-recall, but boxes are rough and some are false.
    /// Fine: each candidate is re-detected in a small window around it at `refine_face_px`
    /// with OpenCV's usual step and neighbours, which confirms it and gives a box as accurate
    /// as a full-frame search.
    fn search(
        &self,
        image: &DecodedImage,
        min_face: f64,
        max_face: f64,
    ) -> Result<SearchResult, FaceError> {
        let gray = gray_as_mat(&image.gray)?;
        let shrink = (self.cfg.detect_face_px / min_face).min(1.0);
        let small;
        let det: &Mat = if shrink < 1.0 {
            let w = ((f64::from(image.gray.width()) * shrink).round() as i32).max(1);
            let h = ((f64::from(image.gray.height()) * shrink).round() as i32).max(1);
            let mut m = Mat::default();
            imgproc::resize(&gray, &mut m, Size::new(w, h), 0.0, 0.0, imgproc::INTER_AREA)?;
            small = m;
            &small
        } else {
            &gray
        };
        let min_px = ((min_face * shrink).floor() as i32).max(24);
        let max_px = ((max_face * shrink).ceil() as i32).max(min_px);
        let (coarse, votes) = self.with_cascade(|c| {
            let mut rects = Vector::<Rect>::new();
            let mut votes = Vector::<i32>::new();
            c.detect_multi_scale2(
                det,
                &mut rects,
                &mut votes,
                self.cfg.coarse_scale_factor,
                self.cfg.coarse_min_neighbors,
                0,
                Size::new(min_px, min_px),
                Size::new(max_px, max_px),
            )?;
            Ok((rects, votes))
        })?;
        let k = 1.0 / shrink;
        let mut candidates: Vec<(Rect, i32)> = coarse
            .iter()
            .zip(votes.iter())
            .map(|(r, n)| {
                let r = Rect::new(
                    (f64::from(r.x) * k).round() as i32,
                    (f64::from(r.y) * k).round() as i32,
                    (f64::from(r.width) * k).round() as i32,
                    (f64::from(r.height) * k).round() as i32,
                );
                (r, n)
            })
            .collect();
        candidates.sort_by_key(|(r, _)| std::cmp::Reverse(r.area()));
        candidates.truncate(self.cfg.max_candidates);

        let mut found: Vec<Rect> = Vec::new();
        let mut unverified = 0usize;
        for (cand, n) in candidates {
            // A candidate inside an already confirmed face is the same face.
            if found.iter().any(|f| rect_iou(f, &cand) > 0.3) {
                continue;
            }
            // Refinement moves a box by at most 1.45× in size: a candidate that cannot outgrow
            // the largest confirmed face is not verified (only counted when the coarse pass was
            // confident about it).
            let largest = found.iter().map(|f| f.width).max().unwrap_or(0);
            if f64::from(cand.width) * 1.45 < f64::from(largest) {
                if n >= 3 {
                    unverified += 1;
                }
                continue;
            }
            if let Some(r) = self.refine(&gray, cand, min_face, max_face)?
                && !found.iter().any(|f| rect_iou(f, &r) > 0.3)
            {
                found.push(r);
            }
        }
        let boxes = sorted_boxes(found.into_iter(), 1.0 / image.scale, image);
        Ok(SearchResult { boxes, unverified })
    }

    /// Re-detects one coarse candidate (gray px) in a window twice its size, scaled so the face
    /// is about `refine_face_px`; `None` when the cascade does not confirm it.
    fn refine(
        &self,
        gray: &Mat,
        cand: Rect,
        min_face: f64,
        max_face: f64,
    ) -> Result<Option<Rect>, FaceError> {
        let (gw, gh) = (gray.cols(), gray.rows());
        let side = f64::from(cand.width.max(cand.height));
        let pad = (side * 0.5).round() as i32;
        let x0 = (cand.x - pad).max(0);
        let y0 = (cand.y - pad).max(0);
        let x1 = (cand.x + cand.width + pad).min(gw);
        let y1 = (cand.y + cand.height + pad).min(gh);
        if x1 - x0 < 24 || y1 - y0 < 24 {
            return Ok(None);
        }
        let roi = Mat::roi(gray, Rect::new(x0, y0, x1 - x0, y1 - y0))?;
        let k = (self.cfg.refine_face_px / side).min(1.0);
        let mut scaled = Mat::default();
        let window: &Mat = if k < 1.0 {
            let w = ((f64::from(x1 - x0) * k).round() as i32).max(24);
            let h = ((f64::from(y1 - y0) * k).round() as i32).max(24);
            imgproc::resize(&roi, &mut scaled, Size::new(w, h), 0.0, 0.0, imgproc::INTER_AREA)?;
            &scaled
        } else {
            scaled = roi.try_clone()?;
            &scaled
        };
        // Sizes around the candidate's, within the requested bounds.
        let lo = (side * 0.7).max(min_face) * k;
        let hi = (side * 1.45).min(max_face.max(side)) * k;
        let lo = (lo.floor() as i32).max(24);
        let hi = (hi.ceil() as i32).max(lo);
        let (rects, votes) = self.with_cascade(|c| {
            let mut rects = Vector::<Rect>::new();
            let mut votes = Vector::<i32>::new();
            c.detect_multi_scale2(
                window,
                &mut rects,
                &mut votes,
                self.cfg.scale_factor,
                self.cfg.min_neighbors,
                0,
                Size::new(lo, lo),
                Size::new(hi, hi),
            )?;
            Ok((rects, votes))
        })?;
        let cc = (
            f64::from(cand.x - x0) + f64::from(cand.width) / 2.0,
            f64::from(cand.y - y0) + f64::from(cand.height) / 2.0,
        );
        // Grouping can leave a nested box or a neighbour's face in the window: take the most
        // confident detection (most raw hits), then the one nearest the candidate's centre.
        let dist = |r: &Rect| {
            let cx = (f64::from(r.x) + f64::from(r.width) / 2.0) / k - cc.0;
            let cy = (f64::from(r.y) + f64::from(r.height) / 2.0) / k - cc.1;
            cx * cx + cy * cy
        };
        let best = rects
            .iter()
            .zip(votes.iter())
            .max_by(|(ra, na), (rb, nb)| na.cmp(nb).then_with(|| dist(rb).total_cmp(&dist(ra))))
            .map(|(r, _)| r);
        Ok(best.map(|r| {
            Rect::new(
                x0 + (f64::from(r.x) / k).round() as i32,
                y0 + (f64::from(r.y) / k).round() as i32,
                (f64::from(r.width) / k).round() as i32,
                (f64::from(r.height) / k).round() as i32,
            )
        }))
    }
}

impl FaceDetector for HaarFaceDetector {
    fn detect(&self, image: &DecodedImage) -> Result<Face, FaceError> {
        let (gw, gh) = image.gray.dimensions();
        if gw < 24 || gh < 24 {
            return Err(FaceError::NoFace);
        }
        let short = f64::from(gw.min(gh));
        let found = self.search(
            image,
            (0.9 * self.cfg.min_face_fraction * short).max(1.0),
            self.cfg.max_face_fraction * short,
        )?;
        let faces_found = found.boxes.len() + found.unverified;
        let boxes = found.boxes;
        let short_orig = image.original_width.min(image.original_height);
        let min_px = self.cfg.min_face_px_for(short_orig);
        let Some(best) = boxes.first().copied() else {
            // Failure path only: look for faces below the bound so the visitor is told to move
            // closer instead of "no face". Bounded to ≥ 24 px on a frame of at most ~480 px.
            let floor = (short / 480.0 * 24.0).max(24.0);
            let upper = 0.9 * self.cfg.min_face_fraction * short;
            if upper > floor {
                let small = self.search(image, floor, upper)?;
                // Only a face that really is below the bound earns "move closer"; a hit at or
                // above it here is one the main search refused, so the photo has no usable face.
                if let Some(face_px) =
                    small.boxes.iter().map(|b| b.width.max(b.height)).find(|&px| px < min_px)
                {
                    return Err(FaceError::FaceTooSmall { face_px, min_px });
                }
            }
            return Err(FaceError::NoFace);
        };
        if best.width.max(best.height) < min_px {
            return Err(FaceError::FaceTooSmall { face_px: best.width.max(best.height), min_px });
        }
        // Back to gray px for cropping (the gray image may be reduced).
        let s = image.scale;
        let face_gray = Rect::new(
            (f64::from(best.x) * s).round() as i32,
            (f64::from(best.y) * s).round() as i32,
            ((f64::from(best.width) * s).round() as i32).max(1),
            ((f64::from(best.height) * s).round() as i32).max(1),
        );
        let (crop, crop_box) = square_crop(&self.cfg, self.cfg.margin, 0.0, image, face_gray)?;
        tracing::debug!(faces_found, ?best, ?crop_box, "face detected");
        Ok(Face {
            crop,
            face_box: best,
            crop_box,
            image_width: image.original_width,
            image_height: image.original_height,
            faces_found,
        })
    }
}

pub use crate::model::FaceDetectorChoice;

/// Builds the chosen detector.
pub fn face_detector(
    choice: FaceDetectorChoice,
    cfg: FaceConfig,
) -> Result<Box<dyn FaceDetector>, FaceError> {
    Ok(match choice {
        FaceDetectorChoice::Learned => Box::new(LearnedFaceDetector::new(cfg)?),
        FaceDetectorChoice::Haar => Box::new(HaarFaceDetector::new(cfg)?),
    })
}

/// BlazeFace's box spans brows to mouth; the Haar cascade's box for the same face (forehead to
/// chin) is about this much larger (median over the dlib photos' faces: 1.16–1.35).
const HAAR_EQUIVALENT: f64 = 1.25;

/// BlazeFace over the decoded photo, the largest face confirmed by the face mesh's own
/// presence score (which drops the detector's rare hits on animals and patterns).
pub struct LearnedFaceDetector {
    cfg: FaceConfig,
    search: SearchConfig,
    models: &'static Models,
}

impl fmt::Debug for LearnedFaceDetector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("LearnedFaceDetector").field("cfg", &self.cfg).finish_non_exhaustive()
    }
}

impl LearnedFaceDetector {
    pub fn new(cfg: FaceConfig) -> Result<Self, FaceError> {
        let search =
            SearchConfig { min_face_fraction: cfg.min_face_fraction, ..SearchConfig::default() };
        Ok(Self { cfg, search, models: models()? })
    }

    /// Faces in gray-image pixels, largest first, each confirmed by the mesh. Public for
    /// benches and tests.
    pub fn detect_faces(&self, image: &DecodedImage) -> Result<Vec<Detection>, FaceError> {
        let dets = search(&self.models.detector, &image.gray, &self.search)?;
        self.confirmed(image, dets)
    }

    fn confirmed(
        &self,
        image: &DecodedImage,
        dets: Vec<Detection>,
    ) -> Result<Vec<Detection>, FaceError> {
        self.confirmed_at(image, dets, 0.5)
    }

    fn confirmed_at(
        &self,
        image: &DecodedImage,
        dets: Vec<Detection>,
        min_presence: f32,
    ) -> Result<Vec<Detection>, FaceError> {
        let mut out = Vec::with_capacity(dets.len());
        let mut checked = 0;
        for d in dets {
            // Only the face that will be drawn needs the mesh's word: the largest ones are
            // checked in turn (at most three) until one is confirmed; the faces after it are
            // smaller and only counted.
            if out.is_empty() && checked < 3 {
                checked += 1;
                let m =
                    mesh::mesh(&self.models.mesh, &image.gray, &mesh::window_from_detection(&d))?;
                if m.presence < min_presence {
                    continue;
                }
            }
            out.push(d);
        }
        Ok(out)
    }
}

impl FaceDetector for LearnedFaceDetector {
    fn detect(&self, image: &DecodedImage) -> Result<Face, FaceError> {
        let (gw, gh) = image.gray.dimensions();
        if gw < 24 || gh < 24 {
            return Err(FaceError::NoFace);
        }
        let short_orig = image.original_width.min(image.original_height);
        let min_px = self.cfg.min_face_px_for(short_orig);
        let to_orig = |d: &Detection| (HAAR_EQUIVALENT * d.side() / image.scale).round() as u32;
        let faces = self.detect_faces(image)?;
        let Some(best) = faces.first().copied() else {
            // Failure path only: small tiles tell "too small" from "no face".
            let small =
                search_tiles(&self.models.detector, &image.gray, 0.3, self.search.min_score)?;
            let small = self.confirmed(image, merge(small, self.search.nms_iou))?;
            // As for Haar: a tile hit at or above the bound is not a face the main pass missed
            // for its size, and telling the visitor "191 px, we need 135" would be nonsense.
            if let Some(face_px) = small.iter().map(to_orig).find(|&px| px < min_px) {
                return Err(FaceError::FaceTooSmall { face_px, min_px });
            }
            return Err(FaceError::NoFace);
        };
        if to_orig(&best) < min_px {
            return Err(FaceError::FaceTooSmall { face_px: to_orig(&best), min_px });
        }
        // Reported (and gated, and cropped) as the box a Haar cascade draws around the same
        // face, so the face-size gate and the crop margins mean what they meant before.
        let side = HAAR_EQUIVALENT * best.side();
        let cy = best.cy - 0.06 * side;
        let face_gray = Rect::new(
            (best.cx - side / 2.0).round() as i32,
            (cy - side / 2.0).round() as i32,
            (side.round() as i32).max(1),
            (side.round() as i32).max(1),
        );
        let face_box = clamp_box(face_gray, 1.0 / image.scale, image);
        let (crop, crop_box) = square_crop(
            &self.cfg,
            self.cfg.learned_margin,
            self.cfg.learned_lift,
            image,
            face_gray,
        )?;
        tracing::debug!(faces_found = faces.len(), ?face_box, ?crop_box, "face detected");
        Ok(Face {
            crop,
            face_box,
            crop_box,
            image_width: image.original_width,
            image_height: image.original_height,
            faces_found: faces.len(),
        })
    }
}

/// A gray-px rectangle that may stick out of the image, clipped and mapped to original px.
fn clamp_box(r: Rect, factor: f64, image: &DecodedImage) -> FaceBox {
    let (gw, gh) = (image.gray.width() as i32, image.gray.height() as i32);
    let x0 = r.x.clamp(0, gw - 1);
    let y0 = r.y.clamp(0, gh - 1);
    let x1 = (r.x + r.width).clamp(x0 + 1, gw);
    let y1 = (r.y + r.height).clamp(y0 + 1, gh);
    to_original_box(Rect::new(x0, y0, x1 - x0, y1 - y0), factor, image)
}

fn square_crop(
    cfg: &FaceConfig,
    margin: f64,
    lift: f64,
    image: &DecodedImage,
    face_gray: Rect,
) -> Result<(GrayImage, FaceBox), FaceError> {
    let (gw, gh) = (image.gray.width() as i32, image.gray.height() as i32);
    let side_want = f64::from(face_gray.width.max(face_gray.height)) * (1.0 + 2.0 * margin);
    // Keep the crop square (the sketch is 1:1): shrink it to fit and shift it inside the
    // frame rather than cutting a non-square piece that would be stretched.
    let side = (side_want.round() as i32).clamp(1, gw.min(gh));
    let cx = f64::from(face_gray.x) + f64::from(face_gray.width) / 2.0;
    // `lift` moves the crop up by a share of the face so the hair fits above it.
    let cy = f64::from(face_gray.y) + f64::from(face_gray.height) * (0.5 - lift);
    let x = ((cx - f64::from(side) / 2.0).round() as i32).clamp(0, gw - side);
    let y = ((cy - f64::from(side) / 2.0).round() as i32).clamp(0, gh - side);
    let roi_rect = Rect::new(x, y, side, side);

    let gray = gray_as_mat(&image.gray)?;
    let roi = Mat::roi(&gray, roi_rect)?;
    let n = cfg.crop_size as i32;
    let interp = if side > n { imgproc::INTER_AREA } else { imgproc::INTER_CUBIC };
    let mut resized = Mat::default();
    imgproc::resize(&roi, &mut resized, Size::new(n, n), 0.0, 0.0, interp)?;
    let tiles = cfg.clahe_tiles.max(1);
    let mut clahe = imgproc::create_clahe(cfg.clahe_clip, Size::new(tiles, tiles))?;
    let mut out = Mat::default();
    clahe.apply(&resized, &mut out)?;
    let crop = mat_to_gray(&out)?;

    let crop_box = to_original_box(roi_rect, 1.0 / image.scale, image);
    Ok((crop, crop_box))
}

fn parse_cascade(xml: &str, cfg: &FaceConfig) -> Result<CascadeClassifier, FaceError> {
    let bad = |m: String| FaceError::Cascade(format!("{}: {m}", cfg.cascade_path.display()));
    let fs = core::FileStorage::new(xml, core::FileStorage_READ | core::FileStorage_MEMORY, "")
        .map_err(|e| bad(e.message))?;
    let mut cascade = CascadeClassifier::default().map_err(|e| bad(e.message))?;
    let node = fs.get_first_top_level_node().map_err(|e| bad(e.message))?;
    let ok = cascade.read(&node).map_err(|e| bad(e.message))?;
    if !ok || cascade.empty().map_err(|e| bad(e.message))? {
        return Err(bad("not a cascade classifier".into()));
    }
    Ok(cascade)
}

/// Confirmed faces (largest first) and how many more the coarse pass was confident about
/// without verifying them (they could not be the largest).
struct SearchResult {
    boxes: Vec<FaceBox>,
    unverified: usize,
}

fn rect_iou(a: &Rect, b: &Rect) -> f64 {
    let x0 = a.x.max(b.x);
    let y0 = a.y.max(b.y);
    let x1 = (a.x + a.width).min(b.x + b.width);
    let y1 = (a.y + a.height).min(b.y + b.height);
    let inter = f64::from((x1 - x0).max(0)) * f64::from((y1 - y0).max(0));
    let union = f64::from(a.area()) + f64::from(b.area()) - inter;
    if union <= 0.0 { 0.0 } else { inter / union }
}

fn to_original_box(r: Rect, factor: f64, image: &DecodedImage) -> FaceBox {
    let (w, h) = (image.original_width, image.original_height);
    let x = ((f64::from(r.x) * factor).round().max(0.0) as u32).min(w.saturating_sub(1));
    let y = ((f64::from(r.y) * factor).round().max(0.0) as u32).min(h.saturating_sub(1));
    let bw = ((f64::from(r.width) * factor).round() as u32).clamp(1, w - x);
    let bh = ((f64::from(r.height) * factor).round() as u32).clamp(1, h - y);
    FaceBox { x, y, width: bw, height: bh }
}

fn sorted_boxes(
    rects: impl Iterator<Item = Rect>,
    factor: f64,
    image: &DecodedImage,
) -> Vec<FaceBox> {
    let mut boxes: Vec<FaceBox> = rects.map(|r| to_original_box(r, factor, image)).collect();
    boxes.sort_by(|a, b| b.area().total_cmp(&a.area()));
    boxes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_of_boxes() {
        let a = FaceBox { x: 0, y: 0, width: 10, height: 10 };
        let b = FaceBox { x: 5, y: 0, width: 10, height: 10 };
        assert!((a.iou(&a) - 1.0).abs() < 1e-12);
        assert!((a.iou(&b) - 50.0 / 150.0).abs() < 1e-12);
        let c = FaceBox { x: 20, y: 20, width: 5, height: 5 };
        assert_eq!(a.iou(&c), 0.0);
    }

    #[test]
    fn blank_image_has_no_face() {
        let det = HaarFaceDetector::new(FaceConfig::default()).unwrap();
        let img = DecodedImage::from_gray(GrayImage::from_pixel(320, 240, image::Luma([128])));
        assert!(matches!(det.detect(&img), Err(FaceError::NoFace)));
    }

    #[test]
    fn missing_cascade_is_a_typed_error() {
        let cfg =
            FaceConfig { cascade_path: "/nonexistent/cascade.xml".into(), ..FaceConfig::default() };
        let err = HaarFaceDetector::new(cfg).unwrap_err();
        assert_eq!(err.code(), "face_detector_unavailable");
    }
}
