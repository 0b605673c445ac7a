//! `instant3d eval-sfm MODEL_DIR (--middlebury PAR --size WxH | --transforms JSON)`:
//! reads a COLMAP model folder and a reference and prints the scores of
//! [`crate::sfm::evaluation::evaluate`] as one `key=value` line for
//! `cargo xtask bench sfm` to read.

use std::path::{Path, PathBuf};

use clap::Args;

use crate::error::{Error, Result};
use crate::io::colmap::read_model_dir;
use crate::io::ground_truth::{middlebury_reconstruction, read_middlebury_par};
use crate::io::transforms_json::{read_transforms_json, reconstruction_from_transforms};
use crate::sfm::evaluation::evaluate;

#[derive(Args, Debug, Clone, PartialEq)]
#[command(group = clap::ArgGroup::new("reference").required(true).args(["middlebury", "transforms"]))]
pub struct EvalSfmArgs {
    /// The COLMAP model folder (cameras, images, points3D; text or binary).
    pub model: PathBuf,
    /// A Middlebury `*_par.txt` of the true cameras (needs --size).
    #[arg(long, value_name = "PAR_FILE", requires = "size")]
    pub middlebury: Option<PathBuf>,
    /// A transforms.json of the true cameras.
    #[arg(long, value_name = "JSON")]
    pub transforms: Option<PathBuf>,
    /// The photos' size, for a reference that does not say it.
    #[arg(long, value_name = "WxH", value_parser = super::size)]
    pub size: Option<(u32, u32)>,
}

fn read(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

pub fn run(args: &EvalSfmArgs) -> Result<String> {
    let estimate = read_model_dir(&args.model)?;
    let reference = match (&args.middlebury, &args.transforms) {
        (Some(par), _) => {
            let (w, h) =
                args.size.ok_or_else(|| Error::InvalidInput { detail: "--middlebury needs --size WxH".into() })?;
            middlebury_reconstruction(&read_middlebury_par(&par.display().to_string(), &read(par)?)?, w, h)
        }
        (None, Some(json)) => {
            let name = json.display().to_string();
            let mut reference =
                reconstruction_from_transforms(&read_transforms_json(&name, &read(json)?, args.size)?, "");
            // A transforms.json may list frames whose image is not shipped (fox lists
            // 67, 50 exist): those are not part of the reference.
            let folder = json.parent().unwrap_or(Path::new("."));
            reference.images.retain(|_, image| folder.join(&image.name).is_file());
            reference
        }
        (None, None) => {
            return Err(Error::InvalidInput { detail: "name a reference: --middlebury or --transforms".into() })
        }
    };
    Ok(evaluate(&estimate, &reference)?.line())
}
