//! [`ImageEntry`] as bytes, so a pool of workers can each decode photos and
//! find their features, and hand the results to the one session that
//! reconstructs: a small versioned little-endian layout, checked on the
//! way in (a damaged message is an error, never a panic).

use super::ImageEntry;
use crate::error::{Error, Result};
use crate::features::sift::{Keypoint, SiftFeatures, DESCRIPTOR_LEN};
use crate::io::exif::{FocalEstimate, FocalSource};
use crate::io::image::DecodedImage;

const MAGIC: &[u8; 8] = b"I3DENTR2";

pub(super) struct Writer(pub(super) Vec<u8>);

impl Writer {
    pub(super) fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(super) fn f32(&mut self, v: f32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(super) fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(super) fn bytes(&mut self, v: &[u8]) {
        self.u32(v.len() as u32);
        self.0.extend_from_slice(v);
    }
}

pub(super) struct Reader<'a> {
    pub(super) bytes: &'a [u8],
    pub(super) at: usize,
}

impl<'a> Reader<'a> {
    pub(super) fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&end| end <= self.bytes.len())
            .ok_or_else(|| Error::InvalidInput { detail: "image entry message is truncated".into() })?;
        let out = &self.bytes[self.at..end];
        self.at = end;
        Ok(out)
    }
    pub(super) fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }
    pub(super) fn f32(&mut self) -> Result<f32> {
        Ok(f32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }
    pub(super) fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }
    pub(super) fn bytes(&mut self) -> Result<&'a [u8]> {
        let n = self.u32()? as usize;
        self.take(n)
    }
    pub(super) fn string(&mut self) -> Result<String> {
        String::from_utf8(self.bytes()?.to_vec())
            .map_err(|_| Error::InvalidInput { detail: "image entry message holds a name that is not UTF-8".into() })
    }
}

fn source_id(source: FocalSource) -> u32 {
    match source {
        FocalSource::Equivalent35mm => 0,
        FocalSource::FocalPlaneResolution => 1,
        FocalSource::Prior => 2,
    }
}

impl ImageEntry {
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut w = Writer(Vec::with_capacity(64 + self.features.len() * (20 + DESCRIPTOR_LEN + 3)));
        w.0.extend_from_slice(MAGIC);
        w.bytes(self.name.as_bytes());
        w.bytes(self.camera_key.as_bytes());
        for v in [self.width, self.height, self.working_size.0, self.working_size.1] {
            w.u32(v);
        }
        w.f64(self.focal.focal_px);
        w.u32(source_id(self.focal.source));
        w.u32(self.features.len() as u32);
        for k in &self.features.keypoints {
            for v in [k.x, k.y, k.scale, k.orientation, k.response] {
                w.f32(v);
            }
        }
        w.bytes(&self.features.descriptors);
        w.bytes(&self.keypoint_colors.concat());
        w.u32(self.thumbnail.width);
        w.u32(self.thumbnail.height);
        w.bytes(&self.thumbnail.rgba);
        w.u32(self.radiance_image.width);
        w.u32(self.radiance_image.height);
        w.bytes(&self.radiance_image.rgba);
        w.0
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let mut r = Reader { bytes, at: 0 };
        if r.take(MAGIC.len())? != MAGIC {
            return Err(Error::InvalidInput { detail: "not an image entry message (wrong magic or version)".into() });
        }
        let name = r.string()?;
        let camera_key = r.string()?;
        let (width, height, ww, wh) = (r.u32()?, r.u32()?, r.u32()?, r.u32()?);
        let focal_px = r.f64()?;
        let source = match r.u32()? {
            0 => FocalSource::Equivalent35mm,
            1 => FocalSource::FocalPlaneResolution,
            2 => FocalSource::Prior,
            other => {
                return Err(Error::InvalidInput {
                    detail: format!("image entry message: unknown focal source {other}"),
                })
            }
        };
        let n = r.u32()? as usize;
        let mut keypoints = Vec::with_capacity(n.min(bytes.len() / 20));
        for _ in 0..n {
            keypoints.push(Keypoint {
                x: r.f32()?,
                y: r.f32()?,
                scale: r.f32()?,
                orientation: r.f32()?,
                response: r.f32()?,
            });
        }
        let descriptors = r.bytes()?.to_vec();
        let colors = r.bytes()?;
        let (tw, th) = (r.u32()?, r.u32()?);
        let thumb = r.bytes()?.to_vec();
        let (rw, rh) = (r.u32()?, r.u32()?);
        let radiance = r.bytes()?.to_vec();
        if descriptors.len() != n * DESCRIPTOR_LEN
            || colors.len() != n * 3
            || thumb.len() != tw as usize * th as usize * 4
            || radiance.len() != rw as usize * rh as usize * 4
            || r.at != bytes.len()
        {
            return Err(Error::InvalidInput { detail: "image entry message: its parts do not agree in size".into() });
        }
        Ok(ImageEntry {
            name,
            width,
            height,
            working_size: (ww, wh),
            focal: FocalEstimate { focal_px, source },
            features: SiftFeatures { keypoints, descriptors },
            keypoint_colors: colors.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            camera_key,
            thumbnail: DecodedImage { width: tw, height: th, rgba: thumb },
            radiance_image: DecodedImage { width: rw, height: rh, rgba: radiance },
        })
    }
}

#[cfg(test)]
mod tests {
    use crate::session::{Event, Session};
    use crate::synthetic::render::{render_textured_scene, RenderOptions};

    #[test]
    fn entries_round_trip_exactly_and_damage_is_an_error() {
        let scene =
            render_textured_scene(&RenderOptions { num_views: 1, width: 160, height: 120, ..Default::default() })
                .unwrap();
        let mut session = Session::new();
        let view = scene.views.into_iter().next().unwrap();
        assert!(matches!(session.add_decoded(&view.name, view.image), Event::ImageDecoded { .. }));
        let entry = &session.images()[0];
        assert!(entry.features.len() > 20);
        let bytes = entry.to_bytes();
        let back = super::ImageEntry::from_bytes(&bytes).unwrap();
        assert_eq!(back.to_bytes(), bytes);
        assert_eq!(back.features, entry.features);
        assert_eq!(back.camera_key, entry.camera_key);
        assert_eq!(back.radiance_image, entry.radiance_image);
        assert_eq!((back.radiance_image.width, back.radiance_image.height), (160, 120));
        for cut in [0, 7, 20, bytes.len() / 2, bytes.len() - 1] {
            assert!(super::ImageEntry::from_bytes(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(super::ImageEntry::from_bytes(&longer).is_err());

        // A second session takes the entry in as if it had decoded the photo itself.
        let mut other = Session::new();
        let event = other.add_entry(back);
        assert!(matches!(event, Event::ImageDecoded { index: 0, .. }), "{event:?}");
        assert_eq!(other.images()[0].features, entry.features);
    }
}
