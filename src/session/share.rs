//! The share file: one `.instant3d` file that holds a finished model, so a
//! person can send it and the page opens it again. It is a stored ZIP
//! (any unzip tool lists it): `instant3d-share.json` first (format, version,
//! counts, the photos that were not placed and why, the training settings
//! of the field), the largest model as a COLMAP binary model in `sparse/0/`,
//! and the radiance field's weight file when there is one. Photos are not
//! in it: what it carries is the result, small enough to send.

use super::{Session, SessionModel};
use crate::error::{Error, Result};
use crate::io::colmap::{read_binary, write_binary};
use crate::io::json::Json;
use crate::io::zip::{read_stored_zip, write_zip};
use crate::nerf::weights::{self, Model};
use crate::sfm::pipeline::PipelineReport;

pub const MANIFEST: &str = "instant3d-share.json";
pub const FORMAT: &str = "instant3d-share";
pub const VERSION: f64 = 1.0;
const WEIGHTS: &str = "radiance.i3dnerf";
pub const EXTENSION: &str = "instant3d";

/// Whether `bytes` look like a share file (a ZIP whose first entry is the manifest).
pub fn is_share_file(bytes: &[u8]) -> bool {
    let name = MANIFEST.as_bytes();
    bytes.len() > 30 + name.len()
        && bytes[..4] == 0x0403_4b50u32.to_le_bytes()
        && u16::from_le_bytes([bytes[26], bytes[27]]) as usize == name.len()
        && &bytes[30..30 + name.len()] == name
}

/// What a share file held besides the model the session now has.
#[derive(Debug)]
pub struct Opened {
    pub radiance: Option<Model>,
    /// The manifest's `radiance_settings` text, as written.
    pub settings: String,
}

impl Session {
    /// The share file of the last reconstruction; `radiance` is a weight
    /// file (see [`crate::nerf::weights`]) to put in it, `settings` a line
    /// saying how it was trained.
    pub fn export_share(&self, radiance: Option<&[u8]>, settings: &str) -> Result<Vec<u8>> {
        let model = self.require_model()?;
        let recon = &model.recon;
        let manifest = Json::object([
            ("format", Json::String(FORMAT.into())),
            ("version", Json::Number(VERSION)),
            ("images", Json::Number(self.images.len() as f64)),
            ("registered_images", Json::Number(recon.images.len() as f64)),
            ("points", Json::Number(recon.points3d.len() as f64)),
            ("radiance", Json::Bool(radiance.is_some())),
            ("radiance_settings", Json::String(settings.into())),
            (
                "unregistered",
                Json::Array(
                    model
                        .unregistered
                        .iter()
                        .map(|(name, why)| {
                            Json::object([("image", Json::String(name.clone())), ("reason", Json::String(why.clone()))])
                        })
                        .collect(),
                ),
            ),
        ]);
        let binary = write_binary(recon)?;
        let mut files = vec![
            (MANIFEST.to_string(), manifest.to_pretty_string().into_bytes()),
            ("sparse/0/cameras.bin".to_string(), binary.cameras),
            ("sparse/0/images.bin".to_string(), binary.images),
            ("sparse/0/points3D.bin".to_string(), binary.points3d),
        ];
        if let Some(bytes) = radiance {
            weights::decode(bytes)?;
            files.push((WEIGHTS.to_string(), bytes.to_vec()));
        }
        write_zip(&files)
    }

    /// Opens a share file: its model becomes this session's (the photos it
    /// came from are not in the file, so it can be shown and exported but
    /// not reconstructed again), and its field, if any, is returned.
    pub fn open_share(&mut self, file_name: &str, bytes: &[u8]) -> Result<Opened> {
        let bad = |detail: String| Error::CorruptFile { file: file_name.to_string(), detail };
        if !is_share_file(bytes) {
            return Err(bad(format!("not an Instant3D share file (a .{EXTENSION} file starts with {MANIFEST})")));
        }
        let files = read_stored_zip(file_name, bytes)?;
        let find = |name: &str| files.iter().find(|(n, _)| n == name).map(|(_, b)| b.as_slice());
        let manifest_bytes = find(MANIFEST).unwrap_or_default();
        crate::limits::at_most(
            file_name,
            "manifest bytes",
            manifest_bytes.len() as u64,
            crate::limits::MAX_MANIFEST_BYTES,
        )?;
        let manifest_text = std::str::from_utf8(manifest_bytes).map_err(|_| bad("its manifest is not UTF-8".into()))?;
        let manifest = Json::parse(manifest_text).map_err(|e| bad(format!("its manifest is not JSON: {e:?}")))?;
        if manifest.get("format").and_then(Json::as_str) != Some(FORMAT) {
            return Err(bad("its manifest does not say it is an Instant3D share file".into()));
        }
        let version = manifest.get("version").and_then(Json::as_f64).unwrap_or(0.0);
        if version > VERSION {
            return Err(bad(format!("it was written by a newer Instant3D (share format {version}; this page reads up to {VERSION}): reload the page to update it")));
        }
        let part = |name: &str| find(name).ok_or_else(|| bad(format!("it lacks {name}")));
        // Errors inside say which part was bad; the share file's name says where it was.
        let inside = |e: Error| match e {
            Error::CorruptFile { file, detail } => bad(format!("{file} inside it: {detail}")),
            Error::LimitExceeded { file: part, limit, value, max } => {
                Error::LimitExceeded { file: format!("{file_name} ({part})"), limit, value, max }
            }
            other => other,
        };
        let recon =
            read_binary(part("sparse/0/cameras.bin")?, part("sparse/0/images.bin")?, part("sparse/0/points3D.bin")?)
                .map_err(inside)?;
        let radiance = find(WEIGHTS).map(weights::decode).transpose().map_err(inside)?;
        let unregistered = manifest
            .get("unregistered")
            .and_then(Json::as_array)
            .unwrap_or_default()
            .iter()
            .filter_map(|item| {
                Some((item.get("image")?.as_str()?.to_string(), item.get("reason")?.as_str()?.to_string()))
            })
            .collect();
        let settings = manifest.get("radiance_settings").and_then(Json::as_str).unwrap_or_default().to_string();
        self.model =
            Some(SessionModel { recon, other_models: Vec::new(), unregistered, report: PipelineReport::default() });
        Ok(Opened { radiance, settings })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::scene::SceneBox;
    use crate::nerf::trainer::{TrainOptions, TrainView, Trainer};

    #[test]
    fn a_share_file_opens_as_the_same_model_and_field_and_damage_is_an_error() {
        let scene = crate::synthetic::render::render_textured_scene(&crate::synthetic::render::RenderOptions {
            width: 64,
            height: 48,
            num_views: 4,
            ..Default::default()
        })
        .unwrap();
        let mut session = Session::new();
        session.model = Some(SessionModel {
            recon: scene.truth.clone(),
            other_models: Vec::new(),
            unregistered: vec![("blurry.jpg".into(), "too few matches".into())],
            report: PipelineReport::default(),
        });
        assert!(session.export_share(Some(b"not weights"), "").is_err(), "a broken weight file is refused, not shared");
        let view = &scene.views[0];
        let image = &scene.truth.images[&1];
        let camera = scene.truth.cameras[&image.camera_id].clone();
        let trainer = Trainer::new(
            &TrainOptions::browser(),
            SceneBox::new(nalgebra::Vector3::zeros(), 4.0).unwrap(),
            vec![TrainView { camera, cam_from_world: image.cam_from_world, image: view.image.clone() }],
        )
        .unwrap();
        let weights = trainer.save_weights();
        let bytes = session.export_share(Some(&weights), "cpu, 2^15").unwrap();
        assert!(is_share_file(&bytes));

        let mut other = Session::new();
        let opened = other.open_share("model.instant3d", &bytes).unwrap();
        let back = &other.model().unwrap().recon;
        assert_eq!(back.images.len(), scene.truth.images.len());
        for (id, im) in &scene.truth.images {
            assert_eq!(back.images[id].name, im.name);
            assert!((back.images[id].cam_from_world.translation - im.cam_from_world.translation).norm() < 1e-12);
        }
        assert_eq!(
            other.model().unwrap().unregistered,
            vec![("blurry.jpg".to_string(), "too few matches".to_string())]
        );
        assert_eq!(opened.settings, "cpu, 2^15");
        let field = opened.radiance.expect("the field came along");
        assert_eq!(
            crate::nerf::weights::encode(
                &field.field,
                &field.field_options,
                &field.occupancy,
                &field.march,
                &field.scene,
                field.steps
            ),
            weights
        );
        // The model exports again as if it had been reconstructed here.
        assert!(other.export_ply().unwrap().len() > 100);

        for cut in [10, bytes.len() / 2, bytes.len() - 1000] {
            assert!(Session::new().open_share("cut.instant3d", &bytes[..cut]).is_err(), "cut at {cut}");
        }
        assert!(Session::new()
            .open_share("photo.png", b"\x89PNG\r\n\x1a\n....")
            .unwrap_err()
            .to_string()
            .contains("not an Instant3D share file"));
    }
}
