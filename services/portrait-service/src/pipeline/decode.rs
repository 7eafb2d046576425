//! Uploaded bytes → grayscale working image: format sniffing, decompression-bomb bound from the
//! header, reduced (DCT-scaled) JPEG decoding and EXIF orientation.
//!
//! A 12-megapixel selfie is never decoded at full size: libjpeg (through OpenCV's
//! `IMREAD_REDUCED_GRAYSCALE_{2,4,8}`) decodes it at 1/2, 1/4 or 1/8 directly from the DCT
//! coefficients, which is what makes face detection at upload time cheap. OpenCV 4.6 applies the
//! EXIF orientation in every `imdecode` mode except `IMREAD_UNCHANGED`, reduced ones included
//! (checked by `tests/face_decode.rs` with a JPEG carrying an orientation tag).

use crate::model::ErrorCode;
use std::io::Cursor;

use image::{GrayImage, ImageDecoder, ImageReader, metadata::Orientation};
use opencv::{
    core::{Mat, MatTraitConst, MatTraitConstManual, Vector},
    imgcodecs,
};

/// Bounds applied to an upload before and while decoding it.
#[derive(Debug, Clone)]
pub struct DecodeLimits {
    /// Largest accepted `width × height` as declared by the header (decompression bombs).
    pub max_pixels: u64,
    /// Largest accepted upload in bytes.
    pub max_bytes: usize,
    /// JPEGs are decoded reduced by 2, 4 or 8 while the longer side stays at least this long.
    pub work_max_side: u32,
    /// Most scans a JPEG may have: every progressive scan is a pass over the whole
    /// coefficient buffer, so thousands of them are a CPU bomb in a small file. Encoders
    /// write 1 (baseline) or about 10 (progressive).
    pub max_scans: usize,
    /// Shortest side accepted (oriented pixels): below the face stage's least face, nothing
    /// in the photo could be drawn, and a reduced decode of a sliver would have no pixels.
    pub min_side: u32,
}

/// The least face side the face stage accepts by default (original pixels): a photo with a
/// shorter side cannot hold one, so it is refused before decoding.
pub const MIN_FACE_PX: u32 = 32;

impl Default for DecodeLimits {
    fn default() -> Self {
        Self {
            max_pixels: 50_000_000,
            max_bytes: 32 * 1024 * 1024,
            work_max_side: 640,
            max_scans: 32,
            min_side: MIN_FACE_PX,
        }
    }
}

/// A decoded upload: the (possibly reduced) grayscale image, already EXIF-oriented.
#[derive(Debug, Clone)]
pub struct DecodedImage {
    pub gray: GrayImage,
    /// Size of the full-resolution image after orientation.
    pub original_width: u32,
    pub original_height: u32,
    /// Gray pixels per original pixel (1.0, 0.5, 0.25 or 0.125 up to rounding).
    pub scale: f64,
    /// MIME type sniffed from the magic bytes.
    pub format: &'static str,
}

impl DecodedImage {
    /// Wraps an already decoded full-resolution grayscale image (tests, camera frames).
    pub fn from_gray(gray: GrayImage) -> Self {
        let (w, h) = gray.dimensions();
        Self { gray, original_width: w, original_height: h, scale: 1.0, format: "image/x-raw-gray" }
    }
}

/// Why an upload could not be turned into an image.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    #[error("This file is not a photo we can read. Please upload a JPEG, PNG or WebP image.")]
    NotAnImage,
    #[error(
        "This {format} image is not supported. Please upload a JPEG, PNG or WebP image instead."
    )]
    Unsupported { format: &'static str },
    #[error(
        "This photo is too large ({width}×{height} pixels; at most {max_pixels} pixels are accepted). Please upload a smaller photo."
    )]
    TooLarge { width: u32, height: u32, max_pixels: u64 },
    #[error(
        "This file is too large ({bytes} bytes; at most {max_bytes} bytes are accepted). Please upload a smaller photo."
    )]
    TooManyBytes { bytes: usize, max_bytes: usize },
    #[error(
        "This photo is too small ({width}×{height} pixels; a face needs at least {min_side} pixels each way). Please upload the photo at full size."
    )]
    TooSmall { width: u32, height: u32, min_side: u32 },
    #[error(
        "This photo looks damaged or incomplete and could not be read ({0}). Please upload it again."
    )]
    Corrupt(String),
}

impl ImageError {
    /// Stable machine-readable code for API error bodies.
    pub fn code(&self) -> &'static str {
        self.error_code().as_str()
    }

    /// The code as the typed [`ErrorCode`].
    pub fn error_code(&self) -> ErrorCode {
        match self {
            ImageError::NotAnImage => ErrorCode::NotAnImage,
            ImageError::Unsupported { .. } => ErrorCode::UnsupportedImage,
            ImageError::TooLarge { .. } | ImageError::TooManyBytes { .. } => {
                ErrorCode::ImageTooLarge
            }
            ImageError::TooSmall { .. } => ErrorCode::ImageTooSmall,
            ImageError::Corrupt(_) => ErrorCode::CorruptImage,
        }
    }
}

/// MIME type of a supported image from its magic bytes, or `None`.
pub fn sniff_image(bytes: &[u8]) -> Option<&'static str> {
    if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Some("image/jpeg")
    } else if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        Some("image/png")
    } else if bytes.len() >= 12 && &bytes[0..4] == b"RIFF" && &bytes[8..12] == b"WEBP" {
        Some("image/webp")
    } else {
        None
    }
}

/// Formats people upload that we recognise but do not decode, so the message can name them.
fn sniff_unsupported(bytes: &[u8]) -> Option<&'static str> {
    if bytes.starts_with(b"GIF8") {
        Some("GIF")
    } else if bytes.starts_with(b"BM") && bytes.len() > 14 {
        Some("BMP")
    } else if bytes.len() >= 12 && &bytes[4..8] == b"ftyp" {
        // ISO-BMFF: HEIC/HEIF/AVIF from phones.
        Some("HEIC/AVIF")
    } else if bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*") {
        Some("TIFF")
    } else {
        None
    }
}

/// Decodes an upload to an EXIF-oriented grayscale image, reduced for large JPEGs.
///
/// The pixel bound is checked on the header's dimensions before any pixel is decoded.
pub fn decode_image(bytes: &[u8], limits: &DecodeLimits) -> Result<DecodedImage, ImageError> {
    let format = match sniff_image(bytes) {
        Some(f) => f,
        None => {
            return Err(match sniff_unsupported(bytes) {
                Some(format) => ImageError::Unsupported { format },
                None => ImageError::NotAnImage,
            });
        }
    };
    if bytes.len() > limits.max_bytes {
        return Err(ImageError::TooManyBytes { bytes: bytes.len(), max_bytes: limits.max_bytes });
    }
    if format == "image/jpeg" {
        // Before anything else reads the file: scan count, frame size, complete data.
        crate::pipeline::jpeg::walk(bytes, limits.max_scans, limits.max_pixels).map_err(
            |e| match e {
                crate::pipeline::jpeg::JpegError::TooLarge { width, height } => {
                    ImageError::TooLarge { width, height, max_pixels: limits.max_pixels }
                }
                other => ImageError::Corrupt(other.to_string()),
            },
        )?;
    }
    let header = read_header(bytes, format)?;
    let pixels = u64::from(header.width) * u64::from(header.height);
    if pixels > limits.max_pixels || header.width == 0 || header.height == 0 {
        if pixels == 0 {
            return Err(ImageError::Corrupt("the header declares an empty image".into()));
        }
        return Err(ImageError::TooLarge {
            width: header.width,
            height: header.height,
            max_pixels: limits.max_pixels,
        });
    }
    let (ow, oh) = if header.swaps_axes {
        (header.height, header.width)
    } else {
        (header.width, header.height)
    };
    let (longer, shorter) = (ow.max(oh), ow.min(oh));
    if shorter < limits.min_side {
        return Err(ImageError::TooSmall { width: ow, height: oh, min_side: limits.min_side });
    }
    let factor = reduction_factor(longer, shorter, limits);
    let flags = match factor {
        8 => imgcodecs::IMREAD_REDUCED_GRAYSCALE_8,
        4 => imgcodecs::IMREAD_REDUCED_GRAYSCALE_4,
        2 => imgcodecs::IMREAD_REDUCED_GRAYSCALE_2,
        _ => imgcodecs::IMREAD_GRAYSCALE,
    };
    let gray = opencv_decode(bytes, flags)?;
    let scale = f64::from(gray.width()) / f64::from(ow);
    tracing::debug!(
        format,
        width = ow,
        height = oh,
        factor,
        gray_width = gray.width(),
        gray_height = gray.height(),
        "decoded upload"
    );
    Ok(DecodedImage { gray, original_width: ow, original_height: oh, scale, format })
}

/// Largest libjpeg DCT reduction (1, 2, 4, 8) that keeps the longer side ≥ `work_max_side`
/// and the shorter side ≥ `min_side`: reduced by the longer side alone, a long sliver would
/// decode to no pixels across.
fn reduction_factor(longer_side: u32, shorter_side: u32, limits: &DecodeLimits) -> u32 {
    [8u32, 4, 2]
        .into_iter()
        .find(|f| {
            longer_side / f >= limits.work_max_side.max(1)
                && shorter_side / f >= limits.min_side.max(1)
        })
        .unwrap_or(1)
}

struct Header {
    width: u32,
    height: u32,
    swaps_axes: bool,
}

/// Dimensions and orientation from the header only (no pixel decoding).
fn read_header(bytes: &[u8], format: &'static str) -> Result<Header, ImageError> {
    let fmt = match format {
        "image/jpeg" => image::ImageFormat::Jpeg,
        "image/png" => image::ImageFormat::Png,
        _ => image::ImageFormat::WebP,
    };
    let mut decoder = ImageReader::with_format(Cursor::new(bytes), fmt)
        .into_decoder()
        .map_err(|e| ImageError::Corrupt(format!("unreadable header: {e}")))?;
    let (width, height) = decoder.dimensions();
    // A broken EXIF block must not reject an otherwise fine photo.
    let orientation = decoder.orientation().unwrap_or(Orientation::NoTransforms);
    let swaps_axes = matches!(
        orientation,
        Orientation::Rotate90
            | Orientation::Rotate270
            | Orientation::Rotate90FlipH
            | Orientation::Rotate270FlipH
    );
    Ok(Header { width, height, swaps_axes })
}

fn opencv_decode(bytes: &[u8], flags: i32) -> Result<GrayImage, ImageError> {
    let buf = Vector::<u8>::from_slice(bytes);
    let mat = imgcodecs::imdecode(&buf, flags)
        .map_err(|e| ImageError::Corrupt(format!("decoder error: {}", e.message)))?;
    if mat.empty() {
        return Err(ImageError::Corrupt("the decoder could not read the pixels".into()));
    }
    mat_to_gray(&mat).map_err(|e| ImageError::Corrupt(format!("decoder error: {}", e.message)))
}

/// Copies a single-channel 8-bit `Mat` into a `GrayImage`.
pub(crate) fn mat_to_gray(mat: &Mat) -> opencv::Result<GrayImage> {
    let owned;
    let mat = if mat.is_continuous() {
        mat
    } else {
        owned = mat.try_clone()?;
        &owned
    };
    let (w, h) = (mat.cols() as u32, mat.rows() as u32);
    let data = mat.data_bytes()?.to_vec();
    GrayImage::from_raw(w, h, data).ok_or_else(|| {
        opencv::Error::new(
            opencv::core::StsBadArg,
            format!("expected an 8-bit single-channel {w}×{h} image"),
        )
    })
}

/// Copies a `GrayImage` into an owned `Mat` (a memcpy of the reduced frame, negligible next to
/// detection, and it keeps OpenCV from holding a borrow).
pub(crate) fn gray_as_mat(img: &GrayImage) -> opencv::Result<Mat> {
    Mat::new_rows_cols_with_data(img.height() as i32, img.width() as i32, img.as_raw())?.try_clone()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sniffs_magic_bytes() {
        assert_eq!(sniff_image(&[0xFF, 0xD8, 0xFF, 0xE0]), Some("image/jpeg"));
        assert_eq!(sniff_image(b"\x89PNG\r\n\x1a\n...."), Some("image/png"));
        assert_eq!(sniff_image(b"RIFF\0\0\0\0WEBPVP8 "), Some("image/webp"));
        assert_eq!(sniff_image(b"GIF89a"), None);
        assert_eq!(sniff_image(b""), None);
    }

    #[test]
    fn reduction_keeps_work_side_and_the_least_side() {
        let l = DecodeLimits { work_max_side: 640, min_side: 32, ..DecodeLimits::default() };
        assert_eq!(reduction_factor(640, 640, &l), 1);
        assert_eq!(reduction_factor(1279, 640, &l), 1);
        assert_eq!(reduction_factor(1280, 640, &l), 2);
        assert_eq!(reduction_factor(4032, 3024, &l), 4);
        assert_eq!(reduction_factor(8000, 6000, &l), 8);
        // A sliver is reduced only as far as its shorter side allows.
        assert_eq!(reduction_factor(20_000, 40, &l), 1);
        assert_eq!(reduction_factor(20_000, 64, &l), 2);
        assert_eq!(reduction_factor(20_000, 255, &l), 4);
    }

    #[test]
    fn text_is_not_an_image() {
        let err = decode_image(b"hello world", &DecodeLimits::default()).unwrap_err();
        assert_eq!(err.code(), "not_an_image");
        let err = decode_image(b"GIF89a\x01\0\x01\0", &DecodeLimits::default()).unwrap_err();
        assert_eq!(err.code(), "unsupported_image");
    }
}
