//! The T block's geometry: its two rectangles, the goal overlap (coverage) and the keypoints.
//!
//! Body-local frame (the reference's): origin at the middle of the bar's top edge, `+y` towards the stem.
//! The bar spans `x in [-60, 60], y in [0, 30]`, the stem `x in [-15, 15], y in [30, 120]` (times the
//! variation's scale). Positions are pixels of the 512 x 512 world, `y` pointing down in images.

use rapier2d::parry::transformation::convex_polygons_intersection_points;
use rapier2d::prelude::Vector;

/// A 2-D pose: position in pixels and angle in radians (world frame).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Pose2 {
    /// x, pixels.
    pub x: f64,
    /// y, pixels.
    pub y: f64,
    /// Angle, radians.
    pub angle_rad: f64,
}

impl Pose2 {
    /// A pose from its parts.
    pub const fn new(x: f64, y: f64, angle_rad: f64) -> Self {
        Self { x, y, angle_rad }
    }

    /// `world_from_local` applied to a body-local point.
    pub fn transform_point(&self, local: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.angle_rad.sin_cos();
        [
            self.x + c * local[0] - s * local[1],
            self.y + s * local[0] + c * local[1],
        ]
    }

    /// `local_from_world` applied to a world point.
    pub fn inverse_transform_point(&self, world: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.angle_rad.sin_cos();
        let d = [world[0] - self.x, world[1] - self.y];
        [c * d[0] + s * d[1], -s * d[0] + c * d[1]]
    }
}

/// The goal pose of the reference: (256, 256, pi/4).
pub const GOAL_POSE: Pose2 = Pose2::new(256.0, 256.0, std::f64::consts::FRAC_PI_4);

/// The T's shape, possibly scaled per axis (variations).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TShape {
    /// Scale along the body x axis (the bar's length).
    pub scale_x: f64,
    /// Scale along the body y axis (the stem's length).
    pub scale_y: f64,
}

impl Default for TShape {
    fn default() -> Self {
        Self {
            scale_x: 1.0,
            scale_y: 1.0,
        }
    }
}

/// Reference T dimensions at scale 1 (pixels): the reference's `scale = 30`, `length = 4`.
const UNIT: f64 = 30.0;
const LENGTH: f64 = 4.0;

impl TShape {
    /// The two rectangles in the body frame, counter-clockwise: `[bar, stem]`, 4 vertices each.
    pub fn local_rects(&self) -> [[[f64; 2]; 4]; 2] {
        let (sx, sy) = (self.scale_x, self.scale_y);
        let half_bar = LENGTH * UNIT / 2.0 * sx;
        let bar_h = UNIT * sy;
        let half_stem = UNIT / 2.0 * sx;
        let stem_end = LENGTH * UNIT * sy;
        [
            [
                [-half_bar, 0.0],
                [half_bar, 0.0],
                [half_bar, bar_h],
                [-half_bar, bar_h],
            ],
            [
                [-half_stem, bar_h],
                [half_stem, bar_h],
                [half_stem, stem_end],
                [-half_stem, stem_end],
            ],
        ]
    }

    /// The T's area in pixels^2 (6300 at scale 1).
    pub fn area(&self) -> f64 {
        let [bar, stem] = self.local_rects();
        rect_area(&bar) + rect_area(&stem)
    }

    /// The centre of gravity in the body frame, as the reference defines it: the unweighted mean of the two
    /// rectangles' centroids, `(0, 45)` at scale 1 (not the area-weighted centroid).
    pub fn local_center_of_gravity(&self) -> [f64; 2] {
        let [bar, stem] = self.local_rects();
        let c1 = centroid(&bar);
        let c2 = centroid(&stem);
        [f64::midpoint(c1[0], c2[0]), f64::midpoint(c1[1], c2[1])]
    }

    /// The moment of inertia the reference gives the block: `moment_for_poly` of the *bar* about the body
    /// origin, counted twice (3000 at mass 1, scale 1; the reference's known bug, kept for fidelity).
    pub fn reference_inertia(&self, mass: f64) -> f64 {
        let [bar, _] = self.local_rects();
        2.0 * moment_for_poly_about_origin(mass, &bar)
    }

    /// The radius of a circle about the centre of gravity that contains the T.
    pub fn bounding_radius(&self) -> f64 {
        let cog = self.local_center_of_gravity();
        self.local_rects()
            .iter()
            .flatten()
            .map(|v| (v[0] - cog[0]).hypot(v[1] - cog[1]))
            .fold(0.0, f64::max)
    }

    /// Distance from a world point to the T of a block at `pose` (0 inside it), pixels.
    pub fn distance_to_point(&self, pose: &Pose2, world: [f64; 2]) -> f64 {
        let local = pose.inverse_transform_point(world);
        self.local_rects()
            .iter()
            .map(|r| {
                let dx = (r[0][0] - local[0]).max(local[0] - r[2][0]).max(0.0);
                let dy = (r[0][1] - local[1]).max(local[1] - r[2][1]).max(0.0);
                dx.hypot(dy)
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// The rectangles in the world frame for a block at `pose`.
    pub fn world_rects(&self, pose: &Pose2) -> [[[f64; 2]; 4]; 2] {
        self.local_rects()
            .map(|r| r.map(|v| pose.transform_point(v)))
    }

    /// Coverage: `area(goal T intersect block T) / area(goal T)` for a block at `block` and the goal at `goal`
    /// (both T's of this shape).
    ///
    /// Each T is the union of two rectangles with disjoint interiors, so the intersection area is the sum of
    /// the four rectangle-rectangle intersections (convex, computed by parry). Computed in the goal's frame,
    /// where coordinates are small, so `f32` geometry loses no meaningful precision.
    pub fn coverage(&self, block: &Pose2, goal: &Pose2) -> f64 {
        let goal_rects = self.local_rects();
        let block_rects = self.local_rects().map(|r| {
            r.map(|v| {
                let w = block.transform_point(v);
                goal.inverse_transform_point(w)
            })
        });
        let to_f32 = |r: &[[f64; 2]; 4]| r.map(|v| Vector::new(v[0] as f32, v[1] as f32));
        let mut scratch = Vec::with_capacity(8);
        let mut inter = 0.0;
        for g in &goal_rects {
            let g32 = to_f32(g);
            for b in &block_rects {
                let b32 = to_f32(b);
                scratch.clear();
                convex_polygons_intersection_points(&g32, &b32, &mut scratch);
                inter += polygon_area_f32(&scratch);
            }
        }
        (inter / self.area()).clamp(0.0, 1.0)
    }

    /// The reference's 9 keypoints in the body frame (see [`KEYPOINTS_UNIT`]), scaled.
    pub fn local_keypoints(&self) -> [[f64; 2]; 9] {
        KEYPOINTS_UNIT.map(|k| [k[0] * self.scale_x, k[1] * self.scale_y])
    }
}

/// Nine keypoints of the unit-scale T in its body frame.
///
/// diffusion_policy picks 9 block keypoints by farthest-point sampling over the rendered block's pixels from
/// a random start; vigil uses the same idea deterministically: farthest-point sampling over the T's area on a
/// 1-px grid, starting from the bar's top-left corner (computed by [`farthest_point_keypoints`], pinned here
/// and checked by a test).
pub const KEYPOINTS_UNIT: [[f64; 2]; 9] = [
    [-59.5, 0.5],
    [14.5, 119.5],
    [59.5, 8.5],
    [-2.5, 47.5],
    [10.5, 0.5],
    [-14.5, 88.5],
    [-24.5, 15.5],
    [30.5, 29.5],
    [14.5, 74.5],
];

/// Farthest-point sampling of `n` points over the unit T's pixel centres, starting from the top-left corner.
pub fn farthest_point_keypoints(n: usize) -> Vec<[f64; 2]> {
    let t = TShape::default();
    let mut pts = Vec::new();
    for rect in t.local_rects() {
        let (x0, y0) = (rect[0][0], rect[0][1]);
        let (x1, y1) = (rect[2][0], rect[2][1]);
        let mut y = y0 + 0.5;
        while y < y1 {
            let mut x = x0 + 0.5;
            while x < x1 {
                pts.push([x, y]);
                x += 1.0;
            }
            y += 1.0;
        }
    }
    let mut chosen = vec![pts[0]];
    let mut dist: Vec<f64> = pts.iter().map(|p| sq_dist(*p, pts[0])).collect();
    while chosen.len() < n {
        // First index of the maximum: deterministic ties.
        let (best, _) = dist
            .iter()
            .enumerate()
            .fold(
                (0, f64::NEG_INFINITY),
                |acc, (i, &d)| if d > acc.1 { (i, d) } else { acc },
            );
        let p = pts[best];
        chosen.push(p);
        for (d, q) in dist.iter_mut().zip(&pts) {
            *d = d.min(sq_dist(*q, p));
        }
    }
    chosen
}

fn sq_dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

fn rect_area(r: &[[f64; 2]; 4]) -> f64 {
    shoelace(r).abs()
}

fn shoelace(poly: &[[f64; 2]]) -> f64 {
    let n = poly.len();
    let mut s = 0.0;
    for i in 0..n {
        let a = poly[i];
        let b = poly[(i + 1) % n];
        s += a[0] * b[1] - b[0] * a[1];
    }
    s / 2.0
}

fn polygon_area_f32(poly: &[Vector]) -> f64 {
    let n = poly.len();
    if n < 3 {
        return 0.0;
    }
    let mut s = 0.0_f64;
    for i in 0..n {
        let a = poly[i];
        let b = poly[(i + 1) % n];
        s += f64::from(a.x) * f64::from(b.y) - f64::from(b.x) * f64::from(a.y);
    }
    (s / 2.0).abs()
}

fn centroid(r: &[[f64; 2]; 4]) -> [f64; 2] {
    let a = shoelace(r);
    let mut cx = 0.0;
    let mut cy = 0.0;
    for i in 0..4 {
        let p = r[i];
        let q = r[(i + 1) % 4];
        let cross = p[0] * q[1] - q[0] * p[1];
        cx += (p[0] + q[0]) * cross;
        cy += (p[1] + q[1]) * cross;
    }
    [cx / (6.0 * a), cy / (6.0 * a)]
}

/// Chipmunk's `cpMomentForPoly` with zero offset: the moment about the body origin.
fn moment_for_poly_about_origin(mass: f64, verts: &[[f64; 2]]) -> f64 {
    let n = verts.len();
    let mut sum1 = 0.0;
    let mut sum2 = 0.0;
    for i in 0..n {
        let v1 = verts[i];
        let v2 = verts[(i + 1) % n];
        let a = v2[0] * v1[1] - v2[1] * v1[0];
        let b = v1[0] * v1[0]
            + v1[1] * v1[1]
            + v1[0] * v2[0]
            + v1[1] * v2[1]
            + v2[0] * v2[0]
            + v2[1] * v2[1];
        sum1 += a * b;
        sum2 += a;
    }
    mass * sum1 / (6.0 * sum2)
}

/// `angle_rad` moved onto the branch nearest `previous_rad` (both radians): successive calls accumulate
/// whole turns instead of wrapping, as long as each step turns by less than half a turn.
pub fn unwrap_angle(previous_rad: f64, angle_rad: f64) -> f64 {
    let turn = std::f64::consts::TAU;
    previous_rad + (angle_rad - previous_rad + turn / 2.0).rem_euclid(turn) - turn / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_constants() {
        let t = TShape::default();
        assert!((t.area() - 6300.0).abs() < 1e-9);
        assert_eq!(t.local_center_of_gravity(), [0.0, 45.0]);
        assert!((t.reference_inertia(1.0) - 3000.0).abs() < 1e-9);
    }

    #[test]
    fn coverage_at_goal_is_one_and_far_is_zero() {
        let t = TShape::default();
        assert!((t.coverage(&GOAL_POSE, &GOAL_POSE) - 1.0).abs() < 1e-6);
        let far = Pose2::new(100.0, 100.0, 0.3);
        assert_eq!(t.coverage(&far, &GOAL_POSE), 0.0);
        // Shifting along the goal's x axis by d loses exactly 120 * d of 6300 (bar 30 + stem 90 tall).
        let d = 2.0;
        let (s, c) = GOAL_POSE.angle_rad.sin_cos();
        let shifted = Pose2::new(
            GOAL_POSE.x + c * d,
            GOAL_POSE.y + s * d,
            GOAL_POSE.angle_rad,
        );
        let expected = 1.0 - 120.0 * d / 6300.0;
        assert!((t.coverage(&shifted, &GOAL_POSE) - expected).abs() < 1e-4);
    }

    #[test]
    fn pinned_keypoints_are_the_farthest_point_samples() {
        let fps = farthest_point_keypoints(9);
        for (a, b) in fps.iter().zip(KEYPOINTS_UNIT.iter()) {
            assert_eq!(a, b, "recompute KEYPOINTS_UNIT: {fps:?}");
        }
    }

    #[test]
    fn distance_to_point_is_zero_inside_and_euclidean_outside() {
        let t = TShape::default();
        let pose = Pose2::new(100.0, 200.0, 0.0);
        assert_eq!(t.distance_to_point(&pose, [100.0, 210.0]), 0.0); // inside the bar
        assert!((t.distance_to_point(&pose, [100.0, 330.0]) - 10.0).abs() < 1e-12); // below the stem
        assert!((t.distance_to_point(&pose, [163.0, 196.0]) - 5.0).abs() < 1e-12); // off the bar's corner
    }

    #[test]
    fn pose_round_trip() {
        let p = Pose2::new(10.0, -3.0, 1.1);
        let w = p.transform_point([4.0, 5.0]);
        let l = p.inverse_transform_point(w);
        assert!((l[0] - 4.0).abs() < 1e-12 && (l[1] - 5.0).abs() < 1e-12);
    }

    #[test]
    fn unwrap_angle_accumulates_turns() {
        let a = unwrap_angle(3.0, -3.0); // -3 is 2 pi - 3 ahead of 3 going counter-clockwise
        assert!((a - (std::f64::consts::TAU - 3.0)).abs() < 1e-12, "{a}");
        assert!((unwrap_angle(-3.0, 3.0) + std::f64::consts::TAU - 3.0).abs() < 1e-12);
        assert!((unwrap_angle(0.1, 0.2) - 0.2).abs() < 1e-12);
    }
}
