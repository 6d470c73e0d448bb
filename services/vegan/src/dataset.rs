//! The labelled frames VEGAN learns from: image + mask PNG pairs listed by a manifest, with
//! near-duplicate removal (§3.3), resizing to the network's square, and writing a cleaned copy.
//!
//! # The format
//!
//! A dataset is a folder holding `manifest.json`:
//!
//! ```json
//! {"schema": "aorta.vegan.dataset.v1",
//!  "frames": [{"image": "seq01/000.png", "mask": "seq01/000_mask.png", "sequence": "seq01"},
//!             {"image": "seq01/001.png", "mask": "seq01/001_mask.png", "sequence": "seq01"}]}
//! ```
//!
//! * `schema` is exactly [`SCHEMA`]; no other keys, at the top or in an entry.
//! * `frames` lists at least one frame. `image` and `mask` are paths relative to the folder; no
//!   file may be listed twice (as an image or as a mask). `sequence` names the acquisition the
//!   frame belongs to: non-empty, not `.` or `..`, without `/` or `\` (it becomes a folder name
//!   when a dataset is written). A sequence's frames are listed together, in time order: a
//!   sequence that resumes after another one began is refused.
//! * Images are 8-bit PNG: greyscale as is (an alpha channel is dropped), RGB or RGBA by their
//!   ITU-R BT.601 luma `Y = round(0.299 R + 0.587 G + 0.114 B)` (alpha dropped). Other bit
//!   depths and palette images are refused.
//! * Masks are 8-bit greyscale PNG of the image's size and binary: 0 is background, 128–255 is
//!   aorta; a value from 1 to 127 is refused as not binary (a 0/1 label map must be scaled to
//!   0/255 first), naming the file and the first such pixel. A mask marking no aorta is
//!   refused: VEGAN generates frames from masks, and a frame without an aorta teaches it nothing.
//! * Every frame has the size of the first.
//!
//! [`load`] checks all of this and names the offending file in every [`DatasetError`];
//! [`write`] produces the same format (masks as 0/255), so a cleaned or resized copy loads again.

use std::collections::{HashMap, HashSet};
use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::ssim::ssim;

/// The manifest's `schema` string.
pub const SCHEMA: &str = "aorta.vegan.dataset.v1";

/// The manifest's file name inside a dataset folder.
pub const MANIFEST: &str = "manifest.json";

/// §3.3: "frames with a Structural Similarity Index greater than 0.98 with respect to the
/// previous frame were discarded".
pub const DEDUP_THRESHOLD: f64 = 0.98;

/// One labelled ultrasound frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Grey levels, row-major, `width·height` of them.
    pub image: Vec<u8>,
    /// Aorta (true) or background, row-major, `width·height` of them.
    pub mask: Vec<bool>,
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// The acquisition sequence the frame belongs to.
    pub sequence: String,
    /// The image file the frame was read from.
    pub source: PathBuf,
}

/// A loaded, validated dataset: at least one frame, all of one size, in manifest order.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// Width of every frame, px.
    pub width: usize,
    /// Height of every frame, px.
    pub height: usize,
    /// The frames, each sequence's together and in time order.
    pub frames: Vec<Frame>,
}

/// Why a dataset cannot be read or written; each names the file and what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The folder has no manifest.
    #[error("{}: no dataset manifest (a dataset folder holds {MANIFEST} with schema \"{SCHEMA}\")", .path.display())]
    MissingManifest {
        /// Where the manifest was looked for.
        path: PathBuf,
    },
    /// A file or folder could not be read or written.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What the system said.
        source: std::io::Error,
    },
    /// The manifest is not valid JSON or not of the manifest's shape.
    #[error("{}: not a valid manifest: {source}", .path.display())]
    BadJson {
        /// The manifest.
        path: PathBuf,
        /// serde_json's error, with its line and column.
        source: serde_json::Error,
    },
    /// The manifest declares another schema.
    #[error("{}: schema is \"{found}\", expected \"{SCHEMA}\"", .path.display())]
    WrongSchema {
        /// The manifest.
        path: PathBuf,
        /// The schema it declares.
        found: String,
    },
    /// No frames.
    #[error("{}: no frames (a dataset needs at least one)", .path.display())]
    EmptyManifest {
        /// The manifest.
        path: PathBuf,
    },
    /// A file is listed more than once.
    #[error("{}: {file} is listed twice, by frames[{first}] and frames[{again}]", .path.display())]
    Duplicate {
        /// The manifest.
        path: PathBuf,
        /// The file, as the manifest names it.
        file: String,
        /// Index of the entry that lists it first.
        first: usize,
        /// Index of the entry that lists it again.
        again: usize,
    },
    /// A sequence name that cannot be a folder name.
    #[error(
        "{}: frames[{index}]: sequence name \"{sequence}\" is empty, \".\" or \"..\", or holds / or \\",
        .path.display()
    )]
    BadSequenceName {
        /// The manifest.
        path: PathBuf,
        /// Index of the frame.
        index: usize,
        /// The name.
        sequence: String,
    },
    /// A sequence's frames are not listed together.
    #[error(
        "{}: frames[{index}]: sequence \"{sequence}\" resumes after another sequence began; list each sequence's frames together, in time order",
        .path.display()
    )]
    SplitSequence {
        /// The manifest.
        path: PathBuf,
        /// Index of the frame that resumes it.
        index: usize,
        /// The sequence.
        sequence: String,
    },
    /// A listed image or mask file does not exist.
    #[error("{}: {what} file not found", .path.display())]
    MissingFile {
        /// The file.
        path: PathBuf,
        /// `"image"` or `"mask"`.
        what: &'static str,
    },
    /// A file is not a PNG that can be decoded.
    #[error("{}: unreadable {what} PNG: {message}", .path.display())]
    UnreadablePng {
        /// The file.
        path: PathBuf,
        /// `"image"` or `"mask"`.
        what: &'static str,
        /// The decoder's message.
        message: String,
    },
    /// A PNG of a bit depth or colour type that this format does not take.
    #[error("{}: a {format} PNG is not supported as {what}; {accepted}", .path.display())]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// `"an image"` or `"a mask"`.
        what: &'static str,
        /// Its bit depth and colour type, e.g. `16-bit greyscale`.
        format: String,
        /// What is accepted instead.
        accepted: &'static str,
    },
    /// Image and mask differ in size.
    #[error(
        "{} is {}×{} but its mask {} is {}×{}",
        .image.display(), .image_size.0, .image_size.1, .mask.display(), .mask_size.0, .mask_size.1
    )]
    SizeMismatch {
        /// The image file.
        image: PathBuf,
        /// The mask file.
        mask: PathBuf,
        /// The image's width and height, px.
        image_size: (usize, usize),
        /// The mask's width and height, px.
        mask_size: (usize, usize),
    },
    /// A mask pixel that is neither background (0) nor aorta (128–255).
    #[error(
        "{}: mask is not binary: value {value} at x = {x}, y = {y} (0 is background, 128–255 aorta; scale a 0/1 label map to 0/255)",
        .path.display()
    )]
    NotBinary {
        /// The mask file.
        path: PathBuf,
        /// The first offending value.
        value: u8,
        /// Its column.
        x: usize,
        /// Its row.
        y: usize,
    },
    /// A mask with no aorta pixel.
    #[error(
        "{}: the mask marks no aorta; VEGAN generates frames from masks and a frame without an aorta teaches it nothing, so leave it out",
        .path.display()
    )]
    EmptyMask {
        /// The mask file.
        path: PathBuf,
    },
    /// A frame whose size differs from the first frame's.
    #[error(
        "all frames must share one size; {} is {width}×{height}, the first is {first_width}×{first_height}",
        .path.display()
    )]
    FrameSize {
        /// The image file.
        path: PathBuf,
        /// Its width, px.
        width: usize,
        /// Its height, px.
        height: usize,
        /// The first frame's width, px.
        first_width: usize,
        /// The first frame's height, px.
        first_height: usize,
    },
    /// The output folder already holds a dataset.
    #[error("{}: already exists; write the dataset to a new folder", .path.display())]
    OutputExists {
        /// The existing manifest.
        path: PathBuf,
    },
    /// A frame handed to [`write`] whose buffers do not hold `width·height` pixels.
    #[error(
        "frame {index} of sequence \"{sequence}\": {image} image and {mask} mask pixels for a {width}×{height} frame"
    )]
    BadFrame {
        /// Index of the frame.
        index: usize,
        /// Its sequence.
        sequence: String,
        /// Pixels in its image.
        image: usize,
        /// Pixels in its mask.
        mask: usize,
        /// Its width, px.
        width: usize,
        /// Its height, px.
        height: usize,
    },
    /// A PNG could not be encoded.
    #[error("{}: cannot write PNG: {message}", .path.display())]
    Encode {
        /// The file.
        path: PathBuf,
        /// The encoder's message.
        message: String,
    },
}

/// The manifest's top level, read first for its schema alone.
#[derive(Deserialize)]
struct Head {
    schema: String,
}

/// The manifest.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Manifest {
    schema: String,
    frames: Vec<Entry>,
}

/// One manifest entry.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Entry {
    image: String,
    mask: String,
    sequence: String,
}

/// Reads and validates the dataset in `dir` (see the module documentation for the format).
pub fn load(dir: &Path) -> Result<Dataset, DatasetError> {
    let manifest_path = dir.join(MANIFEST);
    let text = std::fs::read_to_string(&manifest_path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => DatasetError::MissingManifest { path: manifest_path.clone() },
        _ => DatasetError::Io { path: manifest_path.clone(), source: e },
    })?;
    let bad_json = |source| DatasetError::BadJson { path: manifest_path.clone(), source };
    let head: Head = serde_json::from_str(&text).map_err(bad_json)?;
    if head.schema != SCHEMA {
        return Err(DatasetError::WrongSchema { path: manifest_path, found: head.schema });
    }
    let manifest: Manifest = serde_json::from_str(&text).map_err(bad_json)?;
    if manifest.frames.is_empty() {
        return Err(DatasetError::EmptyManifest { path: manifest_path });
    }
    check_sequences(&manifest_path, manifest.frames.iter().map(|e| e.sequence.as_str()))?;
    let mut listed: HashMap<PathBuf, usize> = HashMap::new();
    for (index, entry) in manifest.frames.iter().enumerate() {
        for file in [&entry.image, &entry.mask] {
            if let Some(&first) = listed.get(Path::new(file)) {
                return Err(DatasetError::Duplicate { path: manifest_path, file: file.clone(), first, again: index });
            }
            listed.insert(PathBuf::from(file), index);
        }
    }
    let mut frames: Vec<Frame> = Vec::with_capacity(manifest.frames.len());
    for entry in &manifest.frames {
        let frame = load_frame(dir, entry)?;
        if let Some(first) = frames.first()
            && (frame.width, frame.height) != (first.width, first.height)
        {
            return Err(DatasetError::FrameSize {
                path: frame.source,
                width: frame.width,
                height: frame.height,
                first_width: first.width,
                first_height: first.height,
            });
        }
        frames.push(frame);
    }
    let (width, height) = frames.first().map_or((0, 0), |f| (f.width, f.height));
    Ok(Dataset { width, height, frames })
}

/// Refuses sequence names that cannot be folder names and sequences that are not listed
/// together; `manifest` is the path the errors name.
fn check_sequences<'a>(manifest: &Path, names: impl Iterator<Item = &'a str>) -> Result<(), DatasetError> {
    let mut finished: HashSet<&str> = HashSet::new();
    let mut current: Option<&str> = None;
    for (index, name) in names.enumerate() {
        if name.is_empty() || name == "." || name == ".." || name.contains(['/', '\\']) {
            return Err(DatasetError::BadSequenceName { path: manifest.to_owned(), index, sequence: name.to_owned() });
        }
        if current == Some(name) {
            continue;
        }
        if finished.contains(name) {
            return Err(DatasetError::SplitSequence { path: manifest.to_owned(), index, sequence: name.to_owned() });
        }
        if let Some(previous) = current {
            finished.insert(previous);
        }
        current = Some(name);
    }
    Ok(())
}

/// Reads one entry's image and mask and checks them against each other.
fn load_frame(dir: &Path, entry: &Entry) -> Result<Frame, DatasetError> {
    let image_path = dir.join(&entry.image);
    let mask_path = dir.join(&entry.mask);
    let image = read_png(&image_path, Role::Image)?;
    let mask = read_png(&mask_path, Role::Mask)?;
    let image_pixels = match image.colour {
        png::ColorType::Grayscale => image.samples,
        png::ColorType::GrayscaleAlpha => image.samples.chunks_exact(2).map(|c| c[0]).collect(),
        png::ColorType::Rgb => image.samples.chunks_exact(3).map(luma).collect(),
        png::ColorType::Rgba => image.samples.chunks_exact(4).map(luma).collect(),
        png::ColorType::Indexed => {
            return Err(Role::Image.unsupported(&image_path, image.colour, png::BitDepth::Eight));
        }
    };
    if mask.colour != png::ColorType::Grayscale {
        return Err(Role::Mask.unsupported(&mask_path, mask.colour, png::BitDepth::Eight));
    }
    if (image.width, image.height) != (mask.width, mask.height) {
        return Err(DatasetError::SizeMismatch {
            image: image_path,
            mask: mask_path,
            image_size: (image.width, image.height),
            mask_size: (mask.width, mask.height),
        });
    }
    if let Some(at) = mask.samples.iter().position(|&v| (1..128).contains(&v)) {
        return Err(DatasetError::NotBinary {
            path: mask_path,
            value: mask.samples[at],
            x: at % mask.width,
            y: at / mask.width,
        });
    }
    let mask_pixels: Vec<bool> = mask.samples.iter().map(|&v| v >= 128).collect();
    if !mask_pixels.contains(&true) {
        return Err(DatasetError::EmptyMask { path: mask_path });
    }
    Ok(Frame {
        image: image_pixels,
        mask: mask_pixels,
        width: image.width,
        height: image.height,
        sequence: entry.sequence.clone(),
        source: image_path,
    })
}

/// Which file of a frame a PNG is.
#[derive(Clone, Copy)]
enum Role {
    Image,
    Mask,
}

impl Role {
    /// `"image"` or `"mask"`.
    fn name(self) -> &'static str {
        match self {
            Role::Image => "image",
            Role::Mask => "mask",
        }
    }

    /// [`DatasetError::Unsupported`] for a PNG of this role in a refused format.
    fn unsupported(self, path: &Path, colour: png::ColorType, depth: png::BitDepth) -> DatasetError {
        let (what, accepted) = match self {
            Role::Image => ("an image", "images are 8-bit greyscale, RGB or RGBA"),
            Role::Mask => ("a mask", "masks are 8-bit greyscale"),
        };
        DatasetError::Unsupported { path: path.to_owned(), what, format: format_name(colour, depth), accepted }
    }
}

/// An 8-bit PNG as decoded, samples interleaved.
struct Png {
    width: usize,
    height: usize,
    colour: png::ColorType,
    samples: Vec<u8>,
}

/// Decodes an 8-bit PNG without transformations.
fn read_png(path: &Path, role: Role) -> Result<Png, DatasetError> {
    let what = role.name();
    let file = std::fs::File::open(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => DatasetError::MissingFile { path: path.to_owned(), what },
        _ => DatasetError::Io { path: path.to_owned(), source: e },
    })?;
    let unreadable =
        |e: &dyn fmt::Display| DatasetError::UnreadablePng { path: path.to_owned(), what, message: e.to_string() };
    let mut reader = png::Decoder::new(std::io::BufReader::new(file)).read_info().map_err(|e| unreadable(&e))?;
    let (colour, depth) = (reader.info().color_type, reader.info().bit_depth);
    if depth != png::BitDepth::Eight {
        return Err(role.unsupported(path, colour, depth));
    }
    let size = reader.output_buffer_size().ok_or_else(|| unreadable(&"image too large"))?;
    let mut samples = vec![0; size];
    let info = reader.next_frame(&mut samples).map_err(|e| unreadable(&e))?;
    samples.truncate(info.buffer_size());
    Ok(Png { width: info.width as usize, height: info.height as usize, colour, samples })
}

/// E.g. `16-bit greyscale`, `8-bit palette`.
fn format_name(colour: png::ColorType, depth: png::BitDepth) -> String {
    let colour = match colour {
        png::ColorType::Grayscale => "greyscale",
        png::ColorType::GrayscaleAlpha => "greyscale + alpha",
        png::ColorType::Rgb => "RGB",
        png::ColorType::Rgba => "RGBA",
        png::ColorType::Indexed => "palette",
    };
    format!("{}-bit {colour}", depth as u8)
}

/// ITU-R BT.601 luma of an RGB(A) pixel, rounded: `(299 R + 587 G + 114 B + 500) / 1000`.
fn luma(rgb: &[u8]) -> u8 {
    let y = (299 * u32::from(rgb[0]) + 587 * u32::from(rgb[1]) + 114 * u32::from(rgb[2]) + 500) / 1000;
    y as u8
}

/// Kept and dropped frames of one sequence.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SequenceDedup {
    /// The sequence.
    pub sequence: String,
    /// Frames kept.
    pub kept: usize,
    /// Frames dropped as near-duplicates of the previous kept one.
    pub dropped: usize,
}

/// What [`deduplicate`] did, per sequence in order of first appearance.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct DedupReport {
    /// One line a sequence.
    pub sequences: Vec<SequenceDedup>,
}

impl DedupReport {
    /// Frames kept, all sequences.
    pub fn kept(&self) -> usize {
        self.sequences.iter().map(|s| s.kept).sum()
    }

    /// Frames dropped, all sequences.
    pub fn dropped(&self) -> usize {
        self.sequences.iter().map(|s| s.dropped).sum()
    }
}

impl fmt::Display for DedupReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for s in &self.sequences {
            writeln!(f, "{}: kept {}, dropped {}", s.sequence, s.kept, s.dropped)?;
        }
        write!(f, "all: kept {}, dropped {}", self.kept(), self.dropped())
    }
}

/// Near-duplicate removal of §3.3: within each sequence, a frame whose image has an SSIM
/// ([`crate::ssim::ssim`]) above `threshold` ([`DEDUP_THRESHOLD`] in the thesis) with the
/// previous *kept* frame of that sequence is dropped. The first frame of a sequence is always
/// kept and frames are never compared across sequences; masks play no part. A frame whose
/// SSIM with the previous kept one cannot be computed (different size, or smaller than the
/// 11×11 window) is kept. The kept frames stay in their order.
pub fn deduplicate(frames: Vec<Frame>, threshold: f64) -> (Vec<Frame>, DedupReport) {
    let mut kept: Vec<Frame> = Vec::with_capacity(frames.len());
    let mut report = DedupReport::default();
    let mut line_of: HashMap<String, usize> = HashMap::new();
    let mut last_kept: HashMap<String, usize> = HashMap::new();
    for frame in frames {
        let line = *line_of.entry(frame.sequence.clone()).or_insert_with(|| {
            report.sequences.push(SequenceDedup { sequence: frame.sequence.clone(), kept: 0, dropped: 0 });
            report.sequences.len() - 1
        });
        let duplicate = last_kept.get(&frame.sequence).is_some_and(|&k| {
            let previous = &kept[k];
            (previous.width, previous.height) == (frame.width, frame.height)
                && ssim(&previous.image, &frame.image, frame.width, frame.height).is_ok_and(|s| s > threshold)
        });
        if duplicate {
            report.sequences[line].dropped += 1;
        } else {
            report.sequences[line].kept += 1;
            last_kept.insert(frame.sequence.clone(), kept.len());
            kept.push(frame);
        }
    }
    (kept, report)
}

/// The frame resampled to `side`×`side` (the network's 4·2^k squares), the aspect ratio not
/// kept. Each axis separately: where it shrinks, area averaging (every output pixel the
/// coverage-weighted mean of the input pixels under it); where it grows, linear interpolation
/// between pixel centres (bilinear over both axes). The mask goes through the same filter as a
/// 0/1 field and a pixel is aorta where that aorta fraction is at least 0.5. Deterministic; a
/// tiny aorta can vanish, which [`write`] then refuses. The frame's buffers hold
/// `width·height` pixels, as every loaded frame's do.
pub fn resize(frame: &Frame, side: usize) -> Frame {
    let columns = axis_weights(frame.width, side);
    let rows = axis_weights(frame.height, side);
    let image: Vec<f64> = frame.image.iter().map(|&p| f64::from(p)).collect();
    let mask: Vec<f64> = frame.mask.iter().map(|&m| if m { 1.0 } else { 0.0 }).collect();
    let image = resample(&image, frame.width, &columns, &rows);
    let mask = resample(&mask, frame.width, &columns, &rows);
    Frame {
        image: image.iter().map(|v| v.round().clamp(0.0, 255.0) as u8).collect(),
        mask: mask.iter().map(|&v| v >= 0.5 - 1e-9).collect(),
        width: side,
        height: side,
        sequence: frame.sequence.clone(),
        source: frame.source.clone(),
    }
}

/// For each of `to` output positions along an axis of `from` pixels, the input pixels and
/// their weights (summing to 1): area coverage where `to ≤ from`, linear interpolation of the
/// pixel centres otherwise.
fn axis_weights(from: usize, to: usize) -> Vec<Vec<(usize, f64)>> {
    if from == 0 {
        return vec![Vec::new(); to];
    }
    let scale = from as f64 / to as f64;
    (0..to)
        .map(|i| {
            if to <= from {
                let (lo, hi) = ((i * from) as f64 / to as f64, ((i + 1) * from) as f64 / to as f64);
                (lo.floor() as usize..(hi.ceil() as usize).min(from))
                    .filter_map(|j| {
                        let overlap = hi.min((j + 1) as f64) - lo.max(j as f64);
                        (overlap > 0.0).then_some((j, overlap / scale))
                    })
                    .collect()
            } else {
                let x = ((i as f64 + 0.5) * scale - 0.5).clamp(0.0, (from - 1) as f64);
                let j = x.floor() as usize;
                let t = x - j as f64;
                if t > 0.0 { vec![(j, 1.0 - t), (j + 1, t)] } else { vec![(j, 1.0)] }
            }
        })
        .collect()
}

/// Applies `columns` along each row of the `width`-wide `field`, then `rows` down each column.
fn resample(field: &[f64], width: usize, columns: &[Vec<(usize, f64)>], rows: &[Vec<(usize, f64)>]) -> Vec<f64> {
    let out_w = columns.len();
    let mut across = vec![0.0; out_w * (field.len().checked_div(width).unwrap_or(0))];
    for (row_in, row_out) in field.chunks_exact(width.max(1)).zip(across.chunks_exact_mut(out_w.max(1))) {
        for (out, weights) in row_out.iter_mut().zip(columns) {
            *out = weights.iter().map(|&(j, w)| w * row_in[j]).sum();
        }
    }
    let mut out = vec![0.0; out_w * rows.len()];
    for (y, weights) in rows.iter().enumerate() {
        for x in 0..out_w {
            out[y * out_w + x] = weights.iter().map(|&(j, w)| w * across[j * out_w + x]).sum();
        }
    }
    out
}

/// Writes `frames` as a dataset in `dir` (created if missing): for the `n`th frame of sequence
/// `s`, `s/nnnnn.png` (8-bit greyscale) and `s/nnnnn_mask.png` (0/255), then `manifest.json`.
/// Everything [`load`] would refuse is refused before any file is written: no frames, a frame
/// whose buffers do not match its size, frames of different sizes, an empty mask, sequence
/// names that cannot be folders, a sequence split by another. A folder that already holds a
/// manifest is refused rather than overwritten.
pub fn write(dir: &Path, frames: &[Frame]) -> Result<(), DatasetError> {
    let manifest_path = dir.join(MANIFEST);
    if manifest_path.exists() {
        return Err(DatasetError::OutputExists { path: manifest_path });
    }
    let first = frames.first().ok_or_else(|| DatasetError::EmptyManifest { path: manifest_path.clone() })?;
    check_sequences(&manifest_path, frames.iter().map(|f| f.sequence.as_str()))?;
    let mut entries = Vec::with_capacity(frames.len());
    let mut counts: HashMap<&str, usize> = HashMap::new();
    for (index, frame) in frames.iter().enumerate() {
        let pixels = frame.width.checked_mul(frame.height);
        if pixels != Some(frame.image.len()) || pixels != Some(frame.mask.len()) {
            return Err(DatasetError::BadFrame {
                index,
                sequence: frame.sequence.clone(),
                image: frame.image.len(),
                mask: frame.mask.len(),
                width: frame.width,
                height: frame.height,
            });
        }
        let n = counts.entry(frame.sequence.as_str()).or_insert(0);
        let entry = Entry {
            image: format!("{}/{:05}.png", frame.sequence, n),
            mask: format!("{}/{:05}_mask.png", frame.sequence, n),
            sequence: frame.sequence.clone(),
        };
        *n += 1;
        if (frame.width, frame.height) != (first.width, first.height) {
            return Err(DatasetError::FrameSize {
                path: dir.join(&entry.image),
                width: frame.width,
                height: frame.height,
                first_width: first.width,
                first_height: first.height,
            });
        }
        if !frame.mask.contains(&true) {
            return Err(DatasetError::EmptyMask { path: dir.join(&entry.mask) });
        }
        entries.push(entry);
    }
    for (frame, entry) in frames.iter().zip(&entries) {
        let folder = dir.join(&frame.sequence);
        std::fs::create_dir_all(&folder).map_err(|e| DatasetError::Io { path: folder, source: e })?;
        write_grey_png(&dir.join(&entry.image), frame.width, frame.height, &frame.image)?;
        let mask: Vec<u8> = frame.mask.iter().map(|&m| if m { 255 } else { 0 }).collect();
        write_grey_png(&dir.join(&entry.mask), frame.width, frame.height, &mask)?;
    }
    let manifest = Manifest { schema: SCHEMA.to_owned(), frames: entries };
    let text = serde_json::to_string_pretty(&manifest)
        .map_err(|e| DatasetError::Encode { path: manifest_path.clone(), message: e.to_string() })?;
    std::fs::write(&manifest_path, text + "\n").map_err(|e| DatasetError::Io { path: manifest_path, source: e })
}

/// Writes an 8-bit greyscale PNG.
fn write_grey_png(path: &Path, width: usize, height: usize, pixels: &[u8]) -> Result<(), DatasetError> {
    let encode = |e: png::EncodingError| DatasetError::Encode { path: path.to_owned(), message: e.to_string() };
    let (w, h) = match (u32::try_from(width), u32::try_from(height)) {
        (Ok(w), Ok(h)) => (w, h),
        _ => {
            return Err(DatasetError::Encode {
                path: path.to_owned(),
                message: format!("{width}×{height} is too large"),
            });
        }
    };
    let file = std::fs::File::create(path).map_err(|e| DatasetError::Io { path: path.to_owned(), source: e })?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(encode)?;
    writer.write_image_data(pixels).map_err(encode)?;
    writer.finish().map_err(encode)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A speckle-like frame of `seq` with a disc-shaped aorta.
    fn frame(seq: &str, width: usize, height: usize, seed: u64) -> Frame {
        let mut state = seed | 1;
        let image = (0..width * height)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (40 + state % 160) as u8
            })
            .collect();
        let (cx, cy, r) = (width as f64 / 2.0, height as f64 / 2.0, width.min(height) as f64 / 4.0);
        let mask = (0..width * height)
            .map(|i| {
                let (x, y) = ((i % width) as f64 + 0.5, (i / width) as f64 + 0.5);
                (x - cx).powi(2) + (y - cy).powi(2) < r * r
            })
            .collect();
        Frame { image, mask, width, height, sequence: seq.to_owned(), source: PathBuf::new() }
    }

    fn write_png(path: &Path, width: u32, height: u32, colour: png::ColorType, depth: png::BitDepth, data: &[u8]) {
        let mut encoder = png::Encoder::new(std::fs::File::create(path).unwrap(), width, height);
        encoder.set_color(colour);
        encoder.set_depth(depth);
        let mut writer = encoder.write_header().unwrap();
        writer.write_image_data(data).unwrap();
        writer.finish().unwrap();
    }

    /// A valid dataset: seq01/00000–00001 and seq02/00000, 16×12.
    fn valid(dir: &Path) {
        write(dir, &[frame("seq01", 16, 12, 1), frame("seq01", 16, 12, 2), frame("seq02", 16, 12, 3)]).unwrap();
    }

    fn load_error(dir: &Path) -> String {
        load(dir).unwrap_err().to_string()
    }

    fn set_manifest(dir: &Path, text: &str) {
        std::fs::write(dir.join(MANIFEST), text).unwrap();
    }

    #[test]
    fn write_then_load_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let frames = vec![frame("seq01", 16, 12, 1), frame("seq01", 16, 12, 2), frame("seq02", 16, 12, 3)];
        write(dir.path(), &frames).unwrap();
        let data = load(dir.path()).unwrap();
        assert_eq!((data.width, data.height, data.frames.len()), (16, 12, 3));
        for (got, want) in data.frames.iter().zip(&frames) {
            assert_eq!((&got.image, &got.mask, &got.sequence), (&want.image, &want.mask, &want.sequence));
        }
        assert_eq!(data.frames[2].source, dir.path().join("seq02/00000.png"));
        let manifest = std::fs::read_to_string(dir.path().join(MANIFEST)).unwrap();
        assert!(manifest.contains(SCHEMA) && manifest.contains("seq01/00001_mask.png"), "{manifest}");
        assert_eq!(load(dir.path()).unwrap(), data, "deterministic");
    }

    #[test]
    fn colour_images_are_read_by_their_luma() {
        let dir = tempfile::tempdir().unwrap();
        valid(dir.path());
        let rgb: Vec<u8> = (0..16 * 12).flat_map(|i| [255, (i % 256) as u8, 0]).collect();
        write_png(&dir.path().join("seq01/00000.png"), 16, 12, png::ColorType::Rgb, png::BitDepth::Eight, &rgb);
        let rgba: Vec<u8> = (0..16 * 12).flat_map(|_| [10, 20, 30, 7]).collect();
        write_png(&dir.path().join("seq02/00000.png"), 16, 12, png::ColorType::Rgba, png::BitDepth::Eight, &rgba);
        let data = load(dir.path()).unwrap();
        assert_eq!(data.frames[0].image[0], 76, "0.299·255 = 76.2");
        assert_eq!(data.frames[0].image[100], 135, "0.299·255 + 0.587·100 = 134.95");
        assert!(data.frames[2].image.iter().all(|&p| p == 18), "3 + 11.74 + 3.42 = 18.2");
    }

    #[test]
    fn manifest_problems_are_refused_naming_the_manifest() {
        let dir = tempfile::tempdir().unwrap();
        let e = load_error(dir.path());
        assert!(e.contains("manifest.json: no dataset manifest"), "{e}");
        valid(dir.path());
        set_manifest(dir.path(), "{\"schema\": \"aorta.vegan.dataset.v1\",\n \"frames\": [}");
        let e = load_error(dir.path());
        assert!(e.contains("manifest.json: not a valid manifest") && e.contains("line 2 column"), "{e}");
        set_manifest(dir.path(), r#"{"schema": "aorta.vegan.dataset.v0", "frames": []}"#);
        let e = load_error(dir.path());
        assert!(e.contains("schema is \"aorta.vegan.dataset.v0\", expected \"aorta.vegan.dataset.v1\""), "{e}");
        set_manifest(dir.path(), r#"{"schema": "aorta.vegan.dataset.v1", "frames": []}"#);
        let e = load_error(dir.path());
        assert!(e.contains("manifest.json: no frames"), "{e}");
        let entry = |image: &str, mask: &str, seq: &str| {
            format!(r#"{{"image": "{image}", "mask": "{mask}", "sequence": "{seq}"}}"#)
        };
        let manifest = |entries: &[String]| format!(r#"{{"schema": "{SCHEMA}", "frames": [{}]}}"#, entries.join(","));
        set_manifest(
            dir.path(),
            r#"{"schema": "aorta.vegan.dataset.v1", "frames": [{"image": "a.png", "msk": "b.png", "sequence": "s"}]}"#,
        );
        let e = load_error(dir.path());
        assert!(e.contains("unknown field `msk`") && e.contains("line 1"), "{e}");
        set_manifest(
            dir.path(),
            &manifest(&[
                entry("seq01/00000.png", "seq01/00000_mask.png", "seq01"),
                entry("seq01/00001.png", "seq01/00000_mask.png", "seq01"),
            ]),
        );
        let e = load_error(dir.path());
        assert!(e.contains("seq01/00000_mask.png is listed twice, by frames[0] and frames[1]"), "{e}");
        set_manifest(
            dir.path(),
            &manifest(&[
                entry("seq01/00000.png", "seq01/00000_mask.png", "seq01"),
                entry("seq02/00000.png", "seq02/00000_mask.png", "seq02"),
                entry("seq01/00001.png", "seq01/00001_mask.png", "seq01"),
            ]),
        );
        let e = load_error(dir.path());
        assert!(e.contains("frames[2]: sequence \"seq01\" resumes after another sequence began"), "{e}");
        set_manifest(dir.path(), &manifest(&[entry("seq01/00000.png", "seq01/00000_mask.png", "../up")]));
        let e = load_error(dir.path());
        assert!(e.contains("frames[0]: sequence name \"../up\""), "{e}");
    }

    /// Damages a valid dataset.
    type Spoil<'a> = Box<dyn Fn() + 'a>;

    #[test]
    fn bad_files_are_refused_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let grey = png::ColorType::Grayscale;
        let eight = png::BitDepth::Eight;
        let cases: Vec<(&str, Spoil, &str)> = vec![
            (
                "missing image",
                Box::new(|| std::fs::remove_file(d.join("seq01/00001.png")).unwrap()),
                "seq01/00001.png: image file not found",
            ),
            (
                "missing mask",
                Box::new(|| std::fs::remove_file(d.join("seq02/00000_mask.png")).unwrap()),
                "seq02/00000_mask.png: mask file not found",
            ),
            (
                "garbage",
                Box::new(|| std::fs::write(d.join("seq01/00000.png"), b"not a png").unwrap()),
                "seq01/00000.png: unreadable image PNG",
            ),
            (
                "16-bit image",
                Box::new(|| {
                    write_png(&d.join("seq01/00000.png"), 16, 12, grey, png::BitDepth::Sixteen, &[0; 16 * 12 * 2])
                }),
                "seq01/00000.png: a 16-bit greyscale PNG is not supported as an image; images are 8-bit greyscale, RGB or RGBA",
            ),
            (
                "RGB mask",
                Box::new(|| {
                    write_png(&d.join("seq01/00000_mask.png"), 16, 12, png::ColorType::Rgb, eight, &[255; 16 * 12 * 3])
                }),
                "seq01/00000_mask.png: a 8-bit RGB PNG is not supported as a mask; masks are 8-bit greyscale",
            ),
            (
                "mask size",
                Box::new(|| write_png(&d.join("seq02/00000_mask.png"), 12, 12, grey, eight, &[255; 12 * 12])),
                "seq02/00000.png is 16×12 but its mask",
            ),
            (
                "not binary",
                Box::new(|| {
                    let mut m = vec![0u8; 16 * 12];
                    m[16 + 3] = 1;
                    write_png(&d.join("seq01/00001_mask.png"), 16, 12, grey, eight, &m);
                }),
                "seq01/00001_mask.png: mask is not binary: value 1 at x = 3, y = 1",
            ),
            (
                "empty mask",
                Box::new(|| write_png(&d.join("seq01/00001_mask.png"), 16, 12, grey, eight, &[0; 16 * 12])),
                "seq01/00001_mask.png: the mask marks no aorta",
            ),
            (
                "frame size",
                Box::new(|| {
                    write_png(&d.join("seq02/00000.png"), 12, 10, grey, eight, &[9; 12 * 10]);
                    write_png(&d.join("seq02/00000_mask.png"), 12, 10, grey, eight, &[255; 12 * 10]);
                }),
                "all frames must share one size; ",
            ),
        ];
        for (name, spoil, message) in cases {
            if d.join(MANIFEST).exists() {
                std::fs::remove_file(d.join(MANIFEST)).unwrap();
            }
            valid(d);
            spoil();
            let e = load_error(d);
            assert!(e.contains(message), "{name}: {e}");
        }
        let e = load_error(d);
        assert!(e.ends_with("seq02/00000.png is 12×10, the first is 16×12"), "{e}");
        let e = DatasetError::SizeMismatch {
            image: "a.png".into(),
            mask: "a_mask.png".into(),
            image_size: (16, 12),
            mask_size: (12, 12),
        };
        assert_eq!(e.to_string(), "a.png is 16×12 but its mask a_mask.png is 12×12");
    }

    #[test]
    fn write_refuses_what_load_would_refuse() {
        let dir = tempfile::tempdir().unwrap();
        let out = |name: &str| dir.path().join(name);
        let e = write(&out("none"), &[]).unwrap_err().to_string();
        assert!(e.contains("no frames"), "{e}");
        let mut empty = frame("seq01", 16, 12, 1);
        empty.mask.fill(false);
        let e = write(&out("empty"), &[frame("seq01", 16, 12, 2), empty]).unwrap_err().to_string();
        assert!(e.contains("empty/seq01/00001_mask.png: the mask marks no aorta"), "{e}");
        let e = write(&out("sizes"), &[frame("s", 16, 12, 1), frame("s", 12, 12, 2)]).unwrap_err().to_string();
        assert!(e.ends_with("sizes/s/00001.png is 12×12, the first is 16×12"), "{e}");
        let mut short = frame("s", 16, 12, 1);
        short.image.pop();
        let e = write(&out("short"), &[short]).unwrap_err().to_string();
        assert_eq!(e, "frame 0 of sequence \"s\": 191 image and 192 mask pixels for a 16×12 frame");
        let e = write(&out("split"), &[frame("a", 16, 12, 1), frame("b", 16, 12, 2), frame("a", 16, 12, 3)]);
        assert!(e.unwrap_err().to_string().contains("sequence \"a\" resumes"));
        assert!(!out("empty").exists() && !out("split").exists(), "nothing written before validation");
        valid(&out("full"));
        let e = write(&out("full"), &[frame("s", 16, 12, 1)]).unwrap_err().to_string();
        assert!(e.contains("full/manifest.json: already exists"), "{e}");
    }

    #[test]
    fn dedup_drops_near_copies_within_a_sequence_only() {
        let a = frame("seq01", 24, 20, 1);
        let b = frame("seq01", 24, 20, 2);
        let frames = vec![a.clone(), a.clone(), b.clone(), a.clone(), a.clone(), frame_in(&a, "seq02")];
        let (kept, report) = deduplicate(frames, DEDUP_THRESHOLD);
        assert_eq!(kept, vec![a.clone(), b, a.clone(), frame_in(&a, "seq02")]);
        assert_eq!(
            report.sequences,
            vec![
                SequenceDedup { sequence: "seq01".into(), kept: 3, dropped: 2 },
                SequenceDedup { sequence: "seq02".into(), kept: 1, dropped: 0 },
            ]
        );
        assert_eq!((report.kept(), report.dropped()), (4, 2));
        assert_eq!(report.to_string(), "seq01: kept 3, dropped 2\nseq02: kept 1, dropped 0\nall: kept 4, dropped 2");
    }

    fn frame_in(f: &Frame, seq: &str) -> Frame {
        Frame { sequence: seq.to_owned(), ..f.clone() }
    }

    #[test]
    fn dedup_compares_with_the_previous_kept_frame() {
        // x1 is close to x0 and x2 close to x1, but x2 is farther from x0: with the threshold
        // between, x1 is dropped and x2 (compared with x0, the previous kept) stays.
        let x0 = frame("s", 24, 20, 5);
        let shifted = |by: u8| Frame { image: x0.image.iter().map(|&p| p + by).collect(), ..x0.clone() };
        let (x1, x2) = (shifted(12), shifted(24));
        let s = |p: &Frame, q: &Frame| ssim(&p.image, &q.image, 24, 20).unwrap();
        let (s01, s12, s02) = (s(&x0, &x1), s(&x1, &x2), s(&x0, &x2));
        assert!(s02 < s01.min(s12), "{s01} {s12} {s02}");
        let threshold = (s02 + s01.min(s12)) / 2.0;
        let (kept, report) = deduplicate(vec![x0.clone(), x1, x2.clone()], threshold);
        assert_eq!(kept, vec![x0, x2]);
        assert_eq!((report.kept(), report.dropped()), (2, 1));
    }

    #[test]
    fn resize_averages_areas_keeps_mask_area_and_is_deterministic() {
        let mut f = frame("s", 4, 4, 1);
        f.image = (0..16).map(|i| (i * 10) as u8).collect();
        let half = resize(&f, 2);
        // Block means: (0+10+40+50)/4 = 25, (20+30+60+70)/4 = 45, …
        assert_eq!(half.image, vec![25, 45, 105, 125]);
        assert_eq!((half.width, half.height), (2, 2));
        assert_eq!(resize(&f, 4).image, f.image, "same size is the identity");
        let area = |f: &Frame| f.mask.iter().filter(|&&m| m).count() as f64 / f.mask.len() as f64;
        let big = frame("s", 96, 72, 3);
        for side in [16, 32, 64, 128, 256] {
            let r = resize(&big, side);
            assert_eq!((r.width, r.height, r.image.len(), r.mask.len()), (side, side, side * side, side * side));
            assert!((area(&r) - area(&big)).abs() < 0.02, "{side}: {} against {}", area(&r), area(&big));
            assert_eq!(resize(&big, side), r, "deterministic");
        }
        let flat = Frame { image: vec![77; 96 * 72], ..big };
        assert!(resize(&flat, 32).image.iter().chain(&resize(&flat, 128).image).all(|&p| p == 77));
    }
}
