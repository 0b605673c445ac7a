//! A reconstruction session as a front end drives it: files go in one at a
//! time, [`Event`]s come out, and the view shows a point cloud of what is
//! known so far. The web worker and the CLI both sit on this; it never
//! touches the DOM or the terminal.

pub mod budget;
mod entry_codec;
mod pairs;
pub mod protocol;
pub mod radiance;
mod reconstruction;
#[cfg(test)]
pub(crate) use reconstruction::tests::sample_run;
pub mod share;
pub mod video;

pub use pairs::PairWork;
pub use reconstruction::{Progress, SessionModel};

use glam::Vec3;

use crate::error::Error;
use crate::features::{detect_and_describe, SiftFeatures, SiftOptions};
use crate::geometry::CameraModel;
use crate::io::exif::FocalEstimate;
use crate::io::image::{intake, intake_browser_decoded, intake_rgba, DecodedImage, IntakeImage, IntakeOptions};
use crate::view::PointCloud;

/// Longest side of the thumbnail each photo keeps for the preview cloud.
const THUMBNAIL_PX: u32 = 48;
/// Longest side of the copy each photo keeps for training the radiance
/// field in the tab, on a desktop: the working copy itself up to 1024 x 768
/// (3 MiB a photo; 150 photos hold 450 MiB); smaller devices keep less
/// ([`budget::training_copy_px`]) and a set too large for the budget is
/// stepped down when training starts ([`budget::training_px`]). Rays sample
/// pixels of these copies, so detail finer than a thumbnail's reaches the field.
pub const RADIANCE_PX: u32 = 1024;

/// A photo the session accepted: its size as decoded, and what the later
/// stages need from its working copy (features, the colour under each
/// keypoint, the focal length); the pixels themselves are not kept.
#[derive(Debug, Clone)]
pub struct ImageEntry {
    pub name: String,
    pub width: u32,
    pub height: u32,
    /// Size of the working copy the features were found in.
    pub working_size: (u32, u32),
    pub focal: FocalEstimate,
    pub features: SiftFeatures,
    /// RGB at each keypoint, for colouring the points it triangulates.
    pub keypoint_colors: Vec<[u8; 3]>,
    /// Photos with equal keys share one camera: make, model, focal length
    /// and working size. Photos without EXIF share by size alone, since a
    /// folder of same-size photos with no metadata is one camera far more
    /// often than not (and bundle adjustment refines the shared focal).
    pub camera_key: String,
    thumbnail: DecodedImage,
    /// The working copy downscaled to at most [`budget::training_copy_px`]
    /// ([`RADIANCE_PX`] on a desktop): what the radiance field trains on.
    pub radiance_image: DecodedImage,
}

/// Which photos share one camera (one focal length and distortion for
/// bundle adjustment to refine).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CameraSharing {
    /// One camera per distinct EXIF make, model and focal length and
    /// working size ([`ImageEntry::camera_key`]); photos without EXIF share
    /// one per size.
    #[default]
    ByKey,
    /// Every photo one camera (the first photo's), as a user who knows the
    /// photos came from one fixed camera says.
    Single,
    /// A camera of its own for every photo (zoom lenses, mixed devices
    /// without EXIF).
    PerPhoto,
}

/// How photos are taken in.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionOptions {
    pub intake: IntakeOptions,
    pub sift: SiftOptions,
    /// SIFT upsamples its first octave only for working copies whose longest
    /// side is below this: at 1600 px photos have features enough without
    /// it (and it costs 4x in the tab), while a 640 px photo has 2-3x more
    /// with it.
    pub upsample_below_px: u32,
    /// What the device says of its memory in GiB (`navigator.deviceMemory`;
    /// 0 when unknown, taken as a desktop): sizes the training copies.
    pub device_memory_gib: f64,
    /// Which photos share a camera.
    pub cameras: CameraSharing,
    /// Every camera in this model instead of SIMPLE_RADIAL (focal length and
    /// principal point kept, new distortion terms at zero).
    pub camera_model: Option<CameraModel>,
    /// Whether each photo keeps its training copy for the radiance field
    /// (up to 3 MiB a photo); a front end that only reconstructs, like the
    /// CLI's `reconstruct`, saves that memory.
    pub keep_training_copies: bool,
}

impl Default for SessionOptions {
    fn default() -> Self {
        Self {
            intake: IntakeOptions::default(),
            sift: SiftOptions::default(),
            upsample_below_px: 1024,
            device_memory_gib: 0.0,
            cameras: CameraSharing::ByKey,
            camera_model: None,
            keep_training_copies: true,
        }
    }
}

protocol::messages! {
    /// What happened, for progress panels and automation: the core's part of
    /// the page's protocol ([`protocol`]), as the `event` of an `event`
    /// message. [`Event::type_name`] is the JS `type`, [`Event::to_json`] the
    /// object the page reads.
    #[derive(Debug, Clone, PartialEq)]
    pub enum Event {
        ImageDecoded = "image-decoded" {
            index "index": usize, name "name": String, width "width": u32, height "height": u32, features "features": usize,
        },
        ImageRejected = "image-rejected" { name "name": String, kind "kind": &'static str, message "message": String },
        /// A pipeline stage's progress ([`Progress::stage`]).
        Stage = "stage" { stage "stage": String, done "done": usize, total "total": usize },
        /// The model grew ([`Progress::model`]): how many photos are placed, and the newest one's name.
        Model = "model" { registered "registered": usize, points "points": usize, newest "newest": Option<String> },
        /// What the view draws with: `webgpu` (with the adapter) or `cpu` (with why, and the adapter request's words).
        Backend = "backend" {
            backend "backend": &'static str, adapter "adapter": Option<String>, software "software": Option<bool>,
            max_buffer_mib "maxBufferMiB": Option<f64>, message "message": Option<String>, detail "detail": Option<String>,
        },
    }
}

/// What a front end drives, the page's compute worker and the CLI alike:
/// photos go in one at a time (a bad one is an event, not an error), then
/// [`Session::reconstruct`] runs SfM with progress, then the exports.
///
/// ```
/// use instant3d::geometry::{reconstruction::ImageId, Reconstruction};
/// use instant3d::session::{Event, Progress, Session};
/// use instant3d::sfm::pipeline::PipelineOptions;
/// use instant3d::synthetic::render::{render_textured_scene, RenderOptions};
///
/// struct Quiet;
/// impl Progress for Quiet {
///     fn stage(&mut self, _stage: &str, _done: usize, _total: usize) {}
///     fn model(&mut self, _model: &Reconstruction, _newest: Option<ImageId>) {}
/// }
///
/// // Sixteen photos of the project's own textured scene on a ring, and a file that is not a photo.
/// let scene = render_textured_scene(&RenderOptions { width: 640, height: 480, focal_px: 560.0, supersampling: 1, ..Default::default() })?;
/// let mut session = Session::new();
/// for (name, png) in scene.png_files()? {
///     assert!(matches!(session.add_image(&name, &png), Event::ImageDecoded { .. }));
/// }
/// assert!(matches!(session.add_image("notes.txt", b"not a photo"), Event::ImageRejected { .. }));
///
/// let model = session.reconstruct(&PipelineOptions::default(), &mut Quiet)?;
/// assert!(model.recon.images.len() >= 14, "{:?}", model.unregistered);
/// assert!(session.export_ply()?.starts_with(b"ply"));
/// # Ok::<(), instant3d::Error>(())
/// ```
#[derive(Debug, Default)]
pub struct Session {
    options: SessionOptions,
    images: Vec<ImageEntry>,
    rejected: Vec<(String, Error)>,
    /// The last reconstruction, if one was run.
    model: Option<SessionModel>,
    /// Pairs planned for a pool of workers, and their results so far.
    plan: Option<pairs::PairPlan>,
}

impl Session {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn with_options(options: SessionOptions) -> Self {
        Self { options, ..Self::default() }
    }

    pub fn options(&self) -> &SessionOptions {
        &self.options
    }

    /// Sizes the training copies of the photos taken in from now on (and
    /// the budget they are stepped down to) for a device with this much memory.
    pub fn set_device_memory(&mut self, gib: f64) {
        self.options.device_memory_gib = if gib.is_finite() && gib > 0.0 { gib } else { 0.0 };
    }

    pub fn images(&self) -> &[ImageEntry] {
        &self.images
    }

    /// Files that were not accepted, each with the reason.
    pub fn rejected(&self) -> &[(String, Error)] {
        &self.rejected
    }

    /// Decodes one file and finds its features. A bad file is reported and
    /// skipped; the session goes on.
    pub fn add_image(&mut self, name: &str, bytes: &[u8]) -> Event {
        match self.prepare_image(name, bytes) {
            Ok(entry) => self.add_entry(entry),
            Err(err) => self.reject(name, err),
        }
    }

    /// Accepts pixels decoded elsewhere (by the browser, for HEIC or AVIF).
    pub fn add_decoded(&mut self, name: &str, image: DecodedImage) -> Event {
        match self.prepare_decoded(name, image) {
            Ok(entry) => self.add_entry(entry),
            Err(err) => self.reject(name, err),
        }
    }

    /// What [`Session::add_image`] does before it changes anything: decode
    /// and find features. A pool of workers runs this, each on its own
    /// session, and sends the entries (see [`ImageEntry::to_bytes`]) to
    /// the one that reconstructs.
    pub fn prepare_image(&self, name: &str, bytes: &[u8]) -> Result<ImageEntry, Error> {
        self.prepare(intake(name, bytes, &self.options.intake)?)
    }

    pub fn prepare_decoded(&self, name: &str, image: DecodedImage) -> Result<ImageEntry, Error> {
        check_pixels(name, &image)?;
        self.prepare(intake_rgba(name, image, &self.options.intake)?)
    }

    /// Pixels the browser decoded from a photo's `original` bytes (HEIC,
    /// AVIF): the EXIF (focal length) comes from those bytes.
    pub fn prepare_browser_decoded(
        &self,
        name: &str,
        image: DecodedImage,
        original: &[u8],
    ) -> Result<ImageEntry, Error> {
        check_pixels(name, &image)?;
        self.prepare(intake_browser_decoded(name, image, original, &self.options.intake)?)
    }

    /// [`Session::add_decoded`] with the photo's original bytes for its EXIF.
    pub fn add_browser_decoded(&mut self, name: &str, image: DecodedImage, original: &[u8]) -> Event {
        match self.prepare_browser_decoded(name, image, original) {
            Ok(entry) => self.add_entry(entry),
            Err(err) => self.reject(name, err),
        }
    }

    fn prepare(&self, image: IntakeImage) -> Result<ImageEntry, Error> {
        let grey = &image.grey;
        let sift = SiftOptions {
            upsample_first_octave: grey.width.max(grey.height) < self.options.upsample_below_px,
            ..self.options.sift.clone()
        };
        let features = detect_and_describe(grey.width as usize, grey.height as usize, &grey.pixels, &sift)?;
        let working = &image.rgba;
        let keypoint_colors = features
            .keypoints
            .iter()
            .map(|k| {
                let x = (k.x.max(0.0) as u32).min(working.width - 1);
                let y = (k.y.max(0.0) as u32).min(working.height - 1);
                let i = ((y * working.width + x) * 4) as usize;
                [working.rgba[i], working.rgba[i + 1], working.rgba[i + 2]]
            })
            .collect();
        let (make, model, focal_mm) = match &image.exif {
            Some(e) => (
                e.make.clone().unwrap_or_default(),
                e.model.clone().unwrap_or_default(),
                e.focal_length_mm.unwrap_or(0.0),
            ),
            None => (String::new(), String::new(), 0.0),
        };
        Ok(ImageEntry {
            camera_key: format!("{make}|{model}|{focal_mm}|{}x{}", working.width, working.height),
            thumbnail: box_downscale(working, THUMBNAIL_PX),
            radiance_image: if self.options.keep_training_copies {
                box_downscale(working, budget::training_copy_px(self.options.device_memory_gib))
            } else {
                DecodedImage { width: 0, height: 0, rgba: Vec::new() }
            },
            name: image.name,
            width: image.original_width,
            height: image.original_height,
            working_size: (working.width, working.height),
            focal: image.focal,
            features,
            keypoint_colors,
        })
    }

    /// Takes in a photo prepared elsewhere (see [`Session::prepare_image`]).
    pub fn add_entry(&mut self, entry: ImageEntry) -> Event {
        let event = Event::ImageDecoded {
            index: self.images.len(),
            name: entry.name.clone(),
            width: entry.width,
            height: entry.height,
            features: entry.features.len(),
        };
        self.images.push(entry);
        event
    }

    /// Records a file the front end could not hand in (unreadable, or a
    /// name the model could not hold), as a bad photo is recorded.
    pub fn reject(&mut self, name: &str, err: Error) -> Event {
        let event = Event::ImageRejected { name: name.to_string(), kind: err.kind(), message: err.to_string() };
        self.rejected.push((name.to_string(), err));
        event
    }

    /// What the view shows before there is a reconstruction: a ground grid
    /// with axes, and each accepted photo as a card of coloured points on a
    /// ring around the origin, facing in.
    pub fn preview_cloud(&self) -> PointCloud {
        let mut cloud = ground_grid();
        let ring_radius = 1.6;
        let card_height = 0.9;
        let count = self.images.len().max(1) as f32;
        for (i, entry) in self.images.iter().enumerate() {
            let angle = std::f32::consts::TAU * i as f32 / count;
            let centre = Vec3::new(angle.sin() * ring_radius, card_height * 0.5 + 0.05, angle.cos() * ring_radius);
            // The card's right vector is tangent to the ring.
            let right = Vec3::new(angle.cos(), 0.0, -angle.sin());
            let thumb = &entry.thumbnail;
            let px = card_height / thumb.height.max(1) as f32;
            for y in 0..thumb.height {
                for x in 0..thumb.width {
                    let i = ((y * thumb.width + x) * 4) as usize;
                    let offset = right * ((x as f32 - thumb.width as f32 * 0.5) * px)
                        + Vec3::Y * ((thumb.height as f32 * 0.5 - y as f32) * px);
                    let c = &thumb.rgba[i..i + 4];
                    cloud.push(centre + offset, [c[0], c[1], c[2], 255]);
                }
            }
        }
        cloud
    }
}

/// A dotted floor and the three axes (x red, y green, z blue), so an empty
/// view still shows where it looks.
fn ground_grid() -> PointCloud {
    let mut cloud = PointCloud::default();
    let steps = 20;
    for i in 0..=steps {
        for j in 0..=steps {
            let (x, z) = (i as f32 / steps as f32 * 4.0 - 2.0, j as f32 / steps as f32 * 4.0 - 2.0);
            cloud.push(Vec3::new(x, 0.0, z), [90, 98, 112, 255]);
        }
    }
    for k in 1..=40 {
        let t = k as f32 / 40.0;
        cloud.push(Vec3::X * t, [230, 70, 60, 255]);
        cloud.push(Vec3::Y * t, [90, 200, 90, 255]);
        cloud.push(Vec3::Z * t, [80, 130, 240, 255]);
    }
    cloud
}

/// Area-averaged downscale so the longest side is at most `max_side`.
pub(crate) fn box_downscale(image: &DecodedImage, max_side: u32) -> DecodedImage {
    let longest = image.width.max(image.height).max(1);
    let scale = (max_side as f32 / longest as f32).min(1.0);
    let (w, h) =
        (((image.width as f32 * scale).round() as u32).max(1), ((image.height as f32 * scale).round() as u32).max(1));
    let mut rgba = Vec::with_capacity((w * h * 4) as usize);
    for y in 0..h {
        let (y0, y1) = (y * image.height / h, ((y + 1) * image.height / h).max(y * image.height / h + 1));
        for x in 0..w {
            let (x0, x1) = (x * image.width / w, ((x + 1) * image.width / w).max(x * image.width / w + 1));
            let mut sum = [0u32; 4];
            for sy in y0..y1 {
                for sx in x0..x1 {
                    let i = ((sy * image.width + sx) * 4) as usize;
                    sum.iter_mut().zip(&image.rgba[i..i + 4]).for_each(|(acc, &v)| *acc += v as u32);
                }
            }
            let n = (y1 - y0) * (x1 - x0);
            rgba.extend(sum.iter().map(|s| (s / n) as u8));
        }
    }
    DecodedImage { width: w, height: h, rgba }
}

fn check_pixels(name: &str, image: &DecodedImage) -> Result<(), Error> {
    if image.width == 0 || image.height == 0 || image.rgba.len() != image.width as usize * image.height as usize * 4 {
        let detail = format!("{} bytes of pixels for a {}x{} image", image.rgba.len(), image.width, image.height);
        return Err(Error::CorruptFile { file: name.to_string(), detail });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(width: u32, height: u32, color: [u8; 4]) -> Vec<u8> {
        let raster = image::RgbaImage::from_pixel(width, height, image::Rgba(color));
        let mut out = std::io::Cursor::new(Vec::new());
        raster.write_to(&mut out, image::ImageFormat::Png).unwrap();
        out.into_inner()
    }

    #[test]
    fn good_files_are_kept_and_bad_ones_reported_without_stopping() {
        let mut session = Session::new();
        let first = session.add_image("a.png", &png(640, 480, [200, 10, 10, 255]));
        let junk = session.add_image("notes.txt", b"not a photo");
        let second = session.add_image("b.png", &png(100, 300, [10, 10, 200, 255]));
        assert_eq!(first, Event::ImageDecoded { index: 0, name: "a.png".into(), width: 640, height: 480, features: 0 });
        assert!(matches!(junk, Event::ImageRejected { kind: "unsupported-format", .. }));
        assert!(matches!(second, Event::ImageDecoded { index: 1, width: 100, height: 300, .. }));
        assert_eq!(session.images().len(), 2);
        assert_eq!(session.rejected().len(), 1);
    }

    #[test]
    fn preview_shows_each_photo_as_points_of_its_colour() {
        let mut session = Session::new();
        let empty = session.preview_cloud().len();
        session.add_image("red.png", &png(640, 480, [200, 10, 10, 255]));
        let cloud = session.preview_cloud();
        let red = cloud.colors.iter().filter(|c| **c == [200, 10, 10, 255]).count();
        assert_eq!(red, 48 * 36, "a 640x480 photo becomes a 48x36 card");
        assert_eq!(cloud.len(), empty + red);
    }

    #[test]
    fn pixels_decoded_elsewhere_are_accepted_and_short_buffers_rejected() {
        let mut session = Session::new();
        let good = DecodedImage { width: 2, height: 1, rgba: vec![255; 8] };
        assert!(matches!(session.add_decoded("a.heic", good), Event::ImageDecoded { width: 2, height: 1, .. }));
        let short = DecodedImage { width: 4, height: 4, rgba: vec![0; 10] };
        assert!(matches!(session.add_decoded("b.heic", short), Event::ImageRejected { kind: "corrupt-file", .. }));
        assert_eq!((session.images().len(), session.rejected().len()), (1, 1));
    }

    #[test]
    fn photos_come_with_features_and_the_colour_under_each() {
        // A dark disc on a light ground: a blob SIFT must find.
        let raster = image::RgbaImage::from_fn(96, 96, |x, y| {
            let d2 = (x as f32 - 48.0).powi(2) + (y as f32 - 40.0).powi(2);
            if d2 < 64.0 {
                image::Rgba([20, 40, 200, 255])
            } else {
                image::Rgba([230, 230, 230, 255])
            }
        });
        let mut png = std::io::Cursor::new(Vec::new());
        raster.write_to(&mut png, image::ImageFormat::Png).unwrap();
        let mut session = Session::new();
        let Event::ImageDecoded { features, .. } = session.add_image("disc.png", png.get_ref()) else {
            panic!("rejected")
        };
        let entry = &session.images()[0];
        assert!(features > 0 && features == entry.features.len(), "{features} features");
        assert_eq!(entry.keypoint_colors.len(), features);
        // The strongest keypoint sits on the disc and takes its blue.
        let strongest = (0..features)
            .max_by(|&a, &b| entry.features.keypoints[a].response.total_cmp(&entry.features.keypoints[b].response))
            .unwrap();
        assert_eq!(entry.keypoint_colors[strongest], [20, 40, 200]);
        assert_eq!(entry.working_size, (96, 96));
    }

    #[test]
    fn box_downscale_averages_blocks() {
        let image = DecodedImage { width: 2, height: 1, rgba: vec![0, 0, 0, 255, 200, 100, 50, 255] };
        let small = box_downscale(&image, 1);
        assert_eq!((small.width, small.height), (1, 1));
        assert_eq!(small.rgba, vec![100, 50, 25, 255]);
    }
}
