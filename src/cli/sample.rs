//! `instant3d sample OUT_DIR [--views N ...]`: the page's built-in sample
//! written as a dataset folder, or a ring of rendered views of its scene
//! (for `cargo xtask bench sfm-scale`).

use std::path::PathBuf;

use clap::Args;

use crate::error::{Error, Result};
use crate::synthetic::render::{demo_sample, write_ring_dir, write_sample_dir, RenderOptions};

#[derive(Args, Debug, Clone, PartialEq)]
pub struct SampleArgs {
    /// The folder to write (OUT_DIR/images, OUT_DIR/sparse/0, OUT_DIR/transforms.json).
    pub out_dir: PathBuf,
    /// Render a ring of this many views instead of the page's 16-view sample.
    #[arg(long, value_name = "N")]
    pub views: Option<usize>,
    /// Size of each view of a ring (focal length 0.875 x width).
    #[arg(long, value_name = "WxH", default_value = "1600x1200", value_parser = super::size)]
    pub size: (u32, u32),
    /// Samples per pixel side when rendering a ring.
    #[arg(long, value_name = "S", default_value_t = 1)]
    pub supersampling: u32,
    /// Views rendered at once.
    #[arg(long, value_name = "T", default_value_t = 1)]
    pub threads: usize,
}

pub fn run(args: &SampleArgs) -> Result<String> {
    let dir = &args.out_dir;
    let Some(views) = args.views else {
        // The same sample as the page's "Try the sample".
        let scene = demo_sample()?;
        write_sample_dir(&scene, dir)?;
        return Ok(format!("wrote {} views with their true cameras to {}", scene.views.len(), dir.display()));
    };
    if views == 0 {
        return Err(Error::InvalidInput { detail: "sample: --views needs at least one view".into() });
    }
    let (width, height) = args.size;
    let options = RenderOptions {
        width,
        height,
        num_views: views,
        focal_px: 0.875 * width as f64,
        supersampling: args.supersampling,
        ..Default::default()
    };
    write_ring_dir(&options, dir, args.threads)?;
    Ok(format!("wrote {views} views of {width}x{height} with their true cameras to {}", dir.display()))
}
