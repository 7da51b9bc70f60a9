//! Orthographic rendering of a [`TableState`]: a top view (left; world x points up the image, y to the
//! left, as seen from above the robot) and a side view (right; x to the right, z up), side by side.
//! Boxes are drawn in their colours, the rack brown, the hook dark grey, the gripper's fingers black; the
//! top view also marks the workspace (`x >= 0.40`, `|xy| < 0.70`).

use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Stroke, Transform};

use super::physics::GRIPPER_OPENING;
use super::state::{
    HOOK_HEAD_LENGTH, HOOK_RADIUS, ObjectKind, ObjectState, Pose3, RACK_THICKNESS, TableState,
};
use crate::pusht::RgbImage;

/// World window of the top view: x range and y half-width, metres.
const TOP_X: [f64; 2] = [-0.35, 0.95];
/// World window of the side view: z range, metres.
const SIDE_Z: [f64; 2] = [-0.1, 0.55];

fn colour(o: &ObjectState) -> (u8, u8, u8) {
    match (o.kind, o.name.as_str()) {
        (ObjectKind::Table, _) => (222, 203, 164),
        (ObjectKind::Rack, _) => (139, 90, 43),
        (ObjectKind::Hook, _) => (70, 70, 70),
        (_, "red_box") => (220, 40, 40),
        (_, "blue_box") => (40, 70, 220),
        (_, "yellow_box") => (235, 200, 30),
        (_, "cyan_box") => (30, 200, 210),
        _ => (150, 150, 150),
    }
}

/// The object's parts as local cuboids `(centre, half extents)`.
fn parts(o: &ObjectState) -> Vec<([f64; 3], [f64; 3])> {
    let [sx, sy, sz] = o.size;
    match o.kind {
        ObjectKind::Box => vec![([0.0; 3], [sx / 2.0, sy / 2.0, sz / 2.0])],
        ObjectKind::Table => vec![([0.0, 0.0, -sz / 2.0], [sx / 2.0, sy / 2.0, sz / 2.0])],
        ObjectKind::Rack => {
            let t = RACK_THICKNESS / 2.0;
            let mut v = vec![([0.0, 0.0, -t], [sx / 2.0, sy / 2.0, t])];
            for (a, b) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                v.push((
                    [a * (sx / 2.0 - t), b * (sy / 2.0 - t), -sz / 2.0 - t],
                    [t, t, sz / 2.0 - t],
                ));
            }
            v
        }
        ObjectKind::Hook => {
            let r = HOOK_RADIUS;
            let hx = sx / 2.0 - r;
            vec![
                ([0.0; 3], [sx / 2.0, r, r]),
                (
                    [hx, HOOK_HEAD_LENGTH / 2.0 - r, 0.0],
                    [r, HOOK_HEAD_LENGTH / 2.0, r],
                ),
            ]
        }
    }
}

fn corners(pose: &Pose3, c: [f64; 3], h: [f64; 3]) -> [[f64; 3]; 8] {
    let mut out = [[0.0; 3]; 8];
    for (i, p) in out.iter_mut().enumerate() {
        let s = |bit: usize| if i & bit == 0 { -1.0 } else { 1.0 };
        *p = pose.transform_point([c[0] + s(1) * h[0], c[1] + s(2) * h[1], c[2] + s(4) * h[2]]);
    }
    out
}

fn paint(rgb: (u8, u8, u8)) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color(Color::from_rgba8(rgb.0, rgb.1, rgb.2, 255));
    p.anti_alias = true;
    p
}

fn fill_poly(pixmap: &mut Pixmap, pts: &[[f32; 2]], rgb: (u8, u8, u8)) {
    let mut pb = PathBuilder::new();
    pb.move_to(pts[0][0], pts[0][1]);
    for p in &pts[1..] {
        pb.line_to(p[0], p[1]);
    }
    pb.close();
    if let Some(path) = pb.finish() {
        pixmap.fill_path(
            &path,
            &paint(rgb),
            FillRule::Winding,
            Transform::identity(),
            None,
        );
        let stroke = Stroke {
            width: 1.0,
            ..Stroke::default()
        };
        pixmap.stroke_path(
            &path,
            &paint((40, 40, 40)),
            &stroke,
            Transform::identity(),
            None,
        );
    }
}

/// Convex hull of 2-D points (monotone chain), counter-clockwise.
fn hull(mut pts: Vec<[f32; 2]>) -> Vec<[f32; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    let cross = |o: [f32; 2], a: [f32; 2], b: [f32; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut lower: Vec<[f32; 2]> = Vec::new();
    for p in &pts {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], *p) <= 0.0 {
            lower.pop();
        }
        lower.push(*p);
    }
    let mut upper: Vec<[f32; 2]> = Vec::new();
    for p in pts.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], *p) <= 0.0 {
            upper.pop();
        }
        upper.push(*p);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

/// Renders the state as a `2 size x size` image (top view left, side view right).
pub fn render(state: &TableState, size: u32) -> RgbImage {
    let size = size.max(16);
    let mut pixmap = Pixmap::new(2 * size, size).unwrap_or_else(|| unreachable!("size >= 16"));
    pixmap.fill(Color::from_rgba8(255, 255, 255, 255));
    let s = f64::from(size);
    let scale = s / (TOP_X[1] - TOP_X[0]);
    // Top view: (x, y) -> (u, v) = (s/2 - y scale, s - (x - x0) scale).
    let top = |p: [f64; 3]| {
        [
            (s / 2.0 - p[1] * scale) as f32,
            (s - (p[0] - TOP_X[0]) * scale) as f32,
        ]
    };
    let side_scale = s / (SIDE_Z[1] - SIDE_Z[0]);
    let side_scale = side_scale.min(scale);
    let side = |p: [f64; 3]| {
        [
            (s + (p[0] - TOP_X[0]) * scale) as f32,
            (s - (p[2] - SIDE_Z[0]) * side_scale) as f32,
        ]
    };
    // Objects in the top view, lowest first; in the side view, farthest (largest y) first.
    let mut order: Vec<&ObjectState> = state.objects.iter().collect();
    order.sort_by(|a, b| a.max_z().total_cmp(&b.max_z()));
    for o in &order {
        for (c, h) in parts(o) {
            let pts: Vec<[f32; 2]> = corners(&o.pose, c, h).iter().map(|p| top(*p)).collect();
            fill_poly(&mut pixmap, &hull(pts), colour(o));
        }
    }
    // Workspace: the x = 0.40 line and the 0.70 arc.
    let mut pb = PathBuilder::new();
    let steps = 64;
    let a0 = (0.40_f64 / 0.70).acos();
    for k in 0..=steps {
        let a = -a0 + 2.0 * a0 * f64::from(k) / f64::from(steps);
        let p = top([0.70 * a.cos(), 0.70 * a.sin(), 0.0]);
        if k == 0 {
            pb.move_to(p[0], p[1]);
        } else {
            pb.line_to(p[0], p[1]);
        }
    }
    pb.close();
    if let Some(path) = pb.finish() {
        let stroke = Stroke {
            width: 1.5,
            ..Stroke::default()
        };
        pixmap.stroke_path(
            &path,
            &paint((60, 160, 60)),
            &stroke,
            Transform::identity(),
            None,
        );
    }
    let mut order: Vec<&ObjectState> = state.objects.iter().collect();
    order.sort_by(|a, b| b.pose.position[1].total_cmp(&a.pose.position[1]));
    for o in &order {
        for (c, h) in parts(o) {
            let pts: Vec<[f32; 2]> = corners(&o.pose, c, h).iter().map(|p| side(*p)).collect();
            fill_poly(&mut pixmap, &hull(pts), colour(o));
        }
    }
    // The gripper's fingers in both views.
    for y in [-1.0, 1.0] {
        let c = [0.0, y * (GRIPPER_OPENING / 2.0 + 0.005), 0.01];
        let h = [0.01, 0.005, 0.03];
        let pts = corners(&state.gripper, c, h);
        fill_poly(
            &mut pixmap,
            &hull(pts.iter().map(|p| top(*p)).collect()),
            (0, 0, 0),
        );
        fill_poly(
            &mut pixmap,
            &hull(pts.iter().map(|p| side(*p)).collect()),
            (0, 0, 0),
        );
    }
    // Divider.
    let mut pb = PathBuilder::new();
    pb.move_to(s as f32, 0.0);
    pb.line_to(s as f32, s as f32);
    if let Some(path) = pb.finish() {
        pixmap.stroke_path(
            &path,
            &paint((0, 0, 0)),
            &Stroke::default(),
            Transform::identity(),
            None,
        );
    }
    RgbImage::from_pixmap(&pixmap)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_draws_boxes_in_their_colours() {
        let state =
            TableState::new([ObjectState::named_box("red_box", 0.5, 0.0, 0.0, 0.0).unwrap()]);
        let img = render(&state, 130);
        assert_eq!((img.width, img.height), (260, 130));
        // Top view: x = 0.5, y = 0 -> u = 65, v = 130 - 0.85 * 100 = 45.
        assert_eq!(img.pixel(65, 45), [220, 40, 40]);
        // Side view: x = 0.5 -> u = 130 + 85 = 215; z = 0.059 -> v = 130 - 0.159 * 100.
        assert_eq!(img.pixel(215, 114), [220, 40, 40]);
    }
}
