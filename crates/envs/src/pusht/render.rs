//! Rendering PushT scenes to RGB images and GIFs (tiny-skia rasterisation, anti-aliased).
//!
//! Colours follow gym-pusht's pygame drawing: white background, light-green goal T, light-slate-grey
//! block, royal-blue agent, light-grey walls. The image is the world's 512 x 512 pixel square scaled to the
//! requested size, `y` pointing down (pygame's convention, as in gym-pusht).

use std::io::Write as _;
use std::path::Path;

use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Stroke, Transform};

#[cfg(test)]
use super::geometry::GOAL_POSE;
use super::geometry::{Pose2, TShape};
use super::physics::AGENT_RADIUS;
use crate::{EnvError, Result};

/// An RGB image, row-major, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `[height, width, 3]` bytes.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// Pixel `(x, y)` as `[r, g, b]`.
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = ((y * self.width + x) * 3) as usize;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// The RGB part of an opaque tiny-skia pixmap.
    pub fn from_pixmap(pixmap: &Pixmap) -> Self {
        let data = pixmap
            .data()
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect();
        Self {
            width: pixmap.width(),
            height: pixmap.height(),
            data,
        }
    }

    /// Encodes the image as an 8-bit RGB PNG (three channels, as the datasets declare `(h, w, 3)` and as
    /// `LeRobot` decodes it).
    ///
    /// # Errors
    /// [`EnvError::Encode`] if the image is empty or the encoder fails.
    pub fn to_png(&self) -> Result<Vec<u8>> {
        let encode_err = |reason: String| EnvError::Encode {
            what: "png",
            reason,
        };
        if self.width == 0 || self.height == 0 {
            return Err(encode_err("zero-sized image".into()));
        }
        let mut out = Vec::new();
        let mut encoder = png::Encoder::new(&mut out, self.width, self.height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder
            .write_header()
            .map_err(|e| encode_err(e.to_string()))?;
        writer
            .write_image_data(&self.data)
            .map_err(|e| encode_err(e.to_string()))?;
        writer.finish().map_err(|e| encode_err(e.to_string()))?;
        Ok(out)
    }
}

/// What a frame shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scene {
    /// Agent centre, pixels.
    pub agent_xy: [f64; 2],
    /// Block body-origin pose.
    pub block: Pose2,
    /// The T's shape.
    pub shape: TShape,
    /// The goal pose, drawn in light green under the block ([`GOAL_POSE`](super::geometry::GOAL_POSE) but in `goal-shift`).
    pub goal: Pose2,
    /// The last action (target), drawn as a red cross when given.
    pub action: Option<[f64; 2]>,
}

const WHITE: (u8, u8, u8) = (255, 255, 255);
const LIGHT_GREEN: (u8, u8, u8) = (144, 238, 144);
const LIGHT_SLATE_GRAY: (u8, u8, u8) = (119, 136, 153);
const ROYAL_BLUE: (u8, u8, u8) = (65, 105, 225);
const LIGHT_GRAY: (u8, u8, u8) = (211, 211, 211);
const RED: (u8, u8, u8) = (255, 0, 0);

fn paint(rgb: (u8, u8, u8)) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color(Color::from_rgba8(rgb.0, rgb.1, rgb.2, 255));
    p.anti_alias = true;
    p
}

fn fill_t(pixmap: &mut Pixmap, shape: &TShape, pose: &Pose2, rgb: (u8, u8, u8), tf: Transform) {
    for rect in shape.world_rects(pose) {
        let mut pb = PathBuilder::new();
        pb.move_to(rect[0][0] as f32, rect[0][1] as f32);
        for p in &rect[1..] {
            pb.line_to(p[0] as f32, p[1] as f32);
        }
        pb.close();
        if let Some(path) = pb.finish() {
            pixmap.fill_path(&path, &paint(rgb), FillRule::Winding, tf, None);
        }
    }
}

/// Renders a scene at `size x size` pixels.
pub fn render(scene: &Scene, size: u32) -> RgbImage {
    let size = size.max(1);
    let mut pixmap = Pixmap::new(size, size).unwrap_or_else(|| unreachable!("size >= 1"));
    pixmap.fill(Color::from_rgba8(WHITE.0, WHITE.1, WHITE.2, 255));
    let s = size as f32 / 512.0;
    let tf = Transform::from_scale(s, s);

    fill_t(&mut pixmap, &scene.shape, &scene.goal, LIGHT_GREEN, tf);

    let mut walls = PathBuilder::new();
    walls.move_to(5.0, 506.0);
    walls.line_to(5.0, 5.0);
    walls.line_to(506.0, 5.0);
    walls.line_to(506.0, 506.0);
    walls.close();
    if let Some(path) = walls.finish() {
        let stroke = Stroke {
            width: 4.0,
            ..Stroke::default()
        };
        pixmap.stroke_path(&path, &paint(LIGHT_GRAY), &stroke, tf, None);
    }

    fill_t(
        &mut pixmap,
        &scene.shape,
        &scene.block,
        LIGHT_SLATE_GRAY,
        tf,
    );

    if let Some(circle) = PathBuilder::from_circle(
        scene.agent_xy[0] as f32,
        scene.agent_xy[1] as f32,
        AGENT_RADIUS as f32,
    ) {
        pixmap.fill_path(&circle, &paint(ROYAL_BLUE), FillRule::Winding, tf, None);
    }

    if let Some(a) = scene.action {
        let mut pb = PathBuilder::new();
        let (x, y, r) = (a[0] as f32, a[1] as f32, 12.0);
        pb.move_to(x - r, y);
        pb.line_to(x + r, y);
        pb.move_to(x, y - r);
        pb.line_to(x, y + r);
        if let Some(path) = pb.finish() {
            let stroke = Stroke {
                width: 3.0,
                ..Stroke::default()
            };
            pixmap.stroke_path(&path, &paint(RED), &stroke, tf, None);
        }
    }

    RgbImage::from_pixmap(&pixmap)
}

/// Writes frames as an animated GIF at `fps` (looping), atomically (temp file + rename).
///
/// # Errors
/// [`EnvError::Io`] on file errors, [`EnvError::Encode`] when the frames are empty or of unequal size.
pub fn write_gif(path: &Path, frames: &[RgbImage], fps: f64) -> Result<()> {
    let first = frames.first().ok_or(EnvError::Encode {
        what: "gif",
        reason: "no frames".into(),
    })?;
    let (w, h) = (first.width, first.height);
    let w16 = u16::try_from(w).map_err(|_| EnvError::Encode {
        what: "gif",
        reason: format!("width {w} > 65535"),
    })?;
    let h16 = u16::try_from(h).map_err(|_| EnvError::Encode {
        what: "gif",
        reason: format!("height {h} > 65535"),
    })?;
    let io_err = |source| EnvError::Io {
        path: path.to_path_buf(),
        source,
    };
    let tmp = path.with_extension("gif.tmp");
    {
        let file = std::fs::File::create(&tmp).map_err(io_err)?;
        let mut buf = std::io::BufWriter::new(file);
        let mut enc = gif::Encoder::new(&mut buf, w16, h16, &[]).map_err(|e| EnvError::Encode {
            what: "gif",
            reason: e.to_string(),
        })?;
        enc.set_repeat(gif::Repeat::Infinite)
            .map_err(|e| EnvError::Encode {
                what: "gif",
                reason: e.to_string(),
            })?;
        let delay_cs = (100.0 / fps.max(1e-3)).round().clamp(1.0, 65535.0) as u16;
        for f in frames {
            if (f.width, f.height) != (w, h) {
                return Err(EnvError::Encode {
                    what: "gif",
                    reason: format!("frame of {}x{} in a {w}x{h} gif", f.width, f.height),
                });
            }
            let mut frame = gif::Frame::from_rgb_speed(w16, h16, &f.data, 20);
            frame.delay = delay_cs;
            enc.write_frame(&frame).map_err(|e| EnvError::Encode {
                what: "gif",
                reason: e.to_string(),
            })?;
        }
        drop(enc);
        buf.flush().map_err(io_err)?;
    }
    std::fs::rename(&tmp, path).map_err(io_err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_draws_agent_block_and_goal() {
        let scene = Scene {
            agent_xy: [100.0, 400.0],
            block: Pose2::new(380.0, 120.0, 0.0),
            shape: TShape::default(),
            goal: GOAL_POSE,
            action: None,
        };
        let img = render(&scene, 512);
        assert_eq!(img.pixel(100, 400), [65, 105, 225]);
        assert_eq!(img.pixel(380, 135), [119, 136, 153]);
        let g = GOAL_POSE.transform_point([0.0, 60.0]);
        assert_eq!(img.pixel(g[0] as u32, g[1] as u32), [144, 238, 144]);
        assert_eq!(img.pixel(40, 40), [255, 255, 255]);
        let small = render(&scene, 96);
        assert_eq!(small.data.len(), 96 * 96 * 3);
        let png = small.to_png().unwrap();
        assert!(png.starts_with(b"\x89PNG"));
        // Three 8-bit channels (colour type 2 in the IHDR chunk), the pixels back exactly.
        assert_eq!((png[24], png[25]), (8, 2));
        let mut reader = png::Decoder::new(std::io::Cursor::new(&png))
            .read_info()
            .unwrap();
        let mut pixels = vec![0; reader.output_buffer_size()];
        reader.next_frame(&mut pixels).unwrap();
        assert_eq!(pixels, small.data);
    }
}
