//! Plain-data scene state ([`TableState`]) and the geometry every other part works on.
//!
//! Nothing here knows about rapier: predicates, the policy state, the sampler and the renderer read a
//! [`TableState`]; the simulator is built from one and hands one back.

use serde::{Deserialize, Serialize};

/// Height of the gripper's pre- and post-poses (and of a held object's grasp point), metres.
pub const PRE_POSE_Z: f64 = 0.4;
/// Table slab: x span (metres).
pub const TABLE_X: [f64; 2] = [-0.3, 0.9];
/// Table slab: y span (metres).
pub const TABLE_Y: [f64; 2] = [-0.45, 0.45];
/// Table slab thickness; its top is at z = 0.
pub const TABLE_THICKNESS: f64 = 0.05;
/// Rack footprint (x, y) and height, metres.
pub const RACK_SIZE: [f64; 3] = [0.22, 0.32, 0.16];
/// Thickness of the rack's top and legs.
pub const RACK_THICKNESS: f64 = 0.01;
/// Hook: handle length (along local x), head length (along local y), radius.
pub const HOOK_HANDLE_LENGTH: f64 = 0.38;
/// Hook head length (along local y).
pub const HOOK_HEAD_LENGTH: f64 = 0.2;
/// The reference's `handle_y` of the hook (STAP's sim domains: -1): the handle lies at the head's -y
/// end, so the head points +y from the handle (ours: the handle along local x at y = 0, the head from
/// its +x end towards +y). In the reference's frame (the bounding box's centre) the handle's axis is at
/// y = -0.09 and the head spans y in [-0.09, 0.11] at x = 0.18; ours is the same shape with the frame
/// 0.09 m lower in y, at the handle's axis.
pub const HOOK_HANDLE_Y: f64 = -1.0;
/// Hook capsule radius.
pub const HOOK_RADIUS: f64 = 0.02;
/// Hook overall bounding box (x, y, z).
pub const HOOK_SIZE: [f64; 3] = [0.40, 0.22, 0.04];
/// Mass of boxes and of the hook, kg.
pub const OBJECT_MASS: f64 = 0.1;
/// Mass of the rack, kg.
pub const RACK_MASS: f64 = 1.0;

/// The four boxes of the domain: name and size (x, y, z), metres.
pub const BOXES: [(&str, [f64; 3]); 4] = [
    ("red_box", [0.05, 0.05, 0.118]),
    ("blue_box", [0.05, 0.05, 0.106]),
    ("yellow_box", [0.057, 0.057, 0.066]),
    ("cyan_box", [0.058, 0.058, 0.07]),
];

/// What an object is; fixes its shape (with its `size`) and what the primitives may do with it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectKind {
    /// The table slab (fixed). Its frame is at the centre of its top surface.
    Table,
    /// The rack: a top on four legs. Its frame is at the centre of its top surface.
    Rack,
    /// The L-shaped hook. Its frame is at the centre of the handle's axis; the handle runs along local x, the
    /// head along local +y from the handle's +x end (the reference's `handle_y = -1`, [`HOOK_HANDLE_Y`]).
    Hook,
    /// A box (cuboid), frame at its centre.
    Box,
}

/// A rigid pose: position (metres) and unit quaternion `[x, y, z, w]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose3 {
    /// Position, metres.
    pub position: [f64; 3],
    /// Rotation as a unit quaternion `[x, y, z, w]`.
    pub rotation: [f64; 4],
}

impl Pose3 {
    /// A pose with a rotation about z only.
    pub fn from_xyz_yaw(position: [f64; 3], yaw_rad: f64) -> Self {
        let (s, c) = (yaw_rad / 2.0).sin_cos();
        Self {
            position,
            rotation: [0.0, 0.0, s, c],
        }
    }

    /// A pose from a position and an axis-angle rotation (axis times angle, radians), the inverse of
    /// [`Self::axis_angle`].
    pub fn from_axis_angle(position: [f64; 3], axis_angle: [f64; 3]) -> Self {
        let angle = (axis_angle[0] * axis_angle[0]
            + axis_angle[1] * axis_angle[1]
            + axis_angle[2] * axis_angle[2])
            .sqrt();
        if angle < 1e-12 {
            return Self {
                position,
                rotation: [0.0, 0.0, 0.0, 1.0],
            };
        }
        let (s, c) = (angle / 2.0).sin_cos();
        let k = s / angle;
        Self {
            position,
            rotation: [axis_angle[0] * k, axis_angle[1] * k, axis_angle[2] * k, c],
        }
    }

    /// The identity pose.
    pub const IDENTITY: Self = Self {
        position: [0.0; 3],
        rotation: [0.0, 0.0, 0.0, 1.0],
    };

    /// Rotates a vector by this pose's rotation.
    pub fn rotate(&self, v: [f64; 3]) -> [f64; 3] {
        quat_rotate(self.rotation, v)
    }

    /// Maps a point from the local frame to the world.
    pub fn transform_point(&self, p: [f64; 3]) -> [f64; 3] {
        let r = self.rotate(p);
        [
            r[0] + self.position[0],
            r[1] + self.position[1],
            r[2] + self.position[2],
        ]
    }

    /// `self * other` (apply `other` first, then `self`).
    #[must_use]
    pub fn compose(&self, other: &Self) -> Self {
        Self {
            position: self.transform_point(other.position),
            rotation: quat_normalize(quat_mul(self.rotation, other.rotation)),
        }
    }

    /// The inverse pose.
    #[must_use]
    pub fn inverse(&self) -> Self {
        let q = [
            -self.rotation[0],
            -self.rotation[1],
            -self.rotation[2],
            self.rotation[3],
        ];
        let p = quat_rotate(q, self.position);
        Self {
            position: [-p[0], -p[1], -p[2]],
            rotation: q,
        }
    }

    /// Yaw angle of the local x axis projected on the xy plane, radians in `(-pi, pi]`.
    pub fn yaw_rad(&self) -> f64 {
        let x = self.rotate([1.0, 0.0, 0.0]);
        x[1].atan2(x[0])
    }

    /// The rotation as an axis-angle vector (axis times angle, angle in `[0, pi]`).
    pub fn axis_angle(&self) -> [f64; 3] {
        let mut q = quat_normalize(self.rotation);
        if q[3] < 0.0 {
            q = [-q[0], -q[1], -q[2], -q[3]];
        }
        let s = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
        if s < 1e-12 {
            return [2.0 * q[0], 2.0 * q[1], 2.0 * q[2]];
        }
        let angle = 2.0 * s.atan2(q[3]);
        [q[0] / s * angle, q[1] / s * angle, q[2] / s * angle]
    }

    /// Angle of the rotation from `self` to `other`, radians in `[0, pi]`.
    pub fn angle_to(&self, other: &Self) -> f64 {
        let a = quat_normalize(self.rotation);
        let b = quat_normalize(other.rotation);
        let dot = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]).abs();
        2.0 * dot.min(1.0).acos()
    }

    /// Distance between the positions, metres.
    pub fn distance_to(&self, other: &Self) -> f64 {
        let d = [
            self.position[0] - other.position[0],
            self.position[1] - other.position[1],
            self.position[2] - other.position[2],
        ];
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
    }
}

/// Hamilton product of quaternions `[x, y, z, w]`.
pub(crate) fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[3] * b[0] + a[0] * b[3] + a[1] * b[2] - a[2] * b[1],
        a[3] * b[1] - a[0] * b[2] + a[1] * b[3] + a[2] * b[0],
        a[3] * b[2] + a[0] * b[1] - a[1] * b[0] + a[2] * b[3],
        a[3] * b[3] - a[0] * b[0] - a[1] * b[1] - a[2] * b[2],
    ]
}

pub(crate) fn quat_normalize(q: [f64; 4]) -> [f64; 4] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if n < 1e-12 {
        [0.0, 0.0, 0.0, 1.0]
    } else {
        [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
    }
}

pub(crate) fn quat_rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    // v' = v + 2 w (u x v) + 2 u x (u x v)
    let u = [q[0], q[1], q[2]];
    let w = q[3];
    let c1 = cross(u, v);
    let c2 = cross(u, c1);
    [
        v[0] + 2.0 * (w * c1[0] + c2[0]),
        v[1] + 2.0 * (w * c1[1] + c2[1]),
        v[2] + 2.0 * (w * c1[2] + c2[2]),
    ]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// One object of the scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectState {
    /// Unique name (`table`, `rack`, `hook`, `red_box`, ...).
    pub name: String,
    /// What it is.
    pub kind: ObjectKind,
    /// World pose of the object's frame (see [`ObjectKind`] for where each kind's frame is).
    pub pose: Pose3,
    /// Bounding-box size (x, y, z) in the object's frame, metres.
    pub size: [f64; 3],
}

impl ObjectState {
    /// The table at its fixed place (frame at the top surface's centre, z = 0).
    pub fn table() -> Self {
        Self {
            name: "table".into(),
            kind: ObjectKind::Table,
            pose: Pose3::from_xyz_yaw([f64::midpoint(TABLE_X[0], TABLE_X[1]), 0.0, 0.0], 0.0),
            size: [
                TABLE_X[1] - TABLE_X[0],
                TABLE_Y[1] - TABLE_Y[0],
                TABLE_THICKNESS,
            ],
        }
    }

    /// The rack standing on the table at `(x, y)` with the given yaw.
    pub fn rack(x: f64, y: f64, yaw_rad: f64) -> Self {
        Self {
            name: "rack".into(),
            kind: ObjectKind::Rack,
            pose: Pose3::from_xyz_yaw([x, y, RACK_SIZE[2]], yaw_rad),
            size: RACK_SIZE,
        }
    }

    /// The hook lying on the table with its handle's centre at `(x, y)`.
    pub fn hook(x: f64, y: f64, yaw_rad: f64) -> Self {
        Self {
            name: "hook".into(),
            kind: ObjectKind::Hook,
            pose: Pose3::from_xyz_yaw([x, y, HOOK_RADIUS], yaw_rad),
            size: HOOK_SIZE,
        }
    }

    /// A named box (one of [`BOXES`]) standing upright at `(x, y)` with its bottom at `bottom_z`.
    /// `None` for an unknown name.
    pub fn named_box(name: &str, x: f64, y: f64, bottom_z: f64, yaw_rad: f64) -> Option<Self> {
        let (_, size) = BOXES.iter().find(|(n, _)| *n == name)?;
        Some(Self {
            name: name.into(),
            kind: ObjectKind::Box,
            pose: Pose3::from_xyz_yaw([x, y, bottom_z + size[2] / 2.0], yaw_rad),
            size: *size,
        })
    }

    /// Bounds `(min, max)` of the object in its own frame.
    pub fn local_bounds(&self) -> ([f64; 3], [f64; 3]) {
        let [sx, sy, sz] = self.size;
        match self.kind {
            ObjectKind::Box => (
                [-sx / 2.0, -sy / 2.0, -sz / 2.0],
                [sx / 2.0, sy / 2.0, sz / 2.0],
            ),
            ObjectKind::Table | ObjectKind::Rack => {
                ([-sx / 2.0, -sy / 2.0, -sz], [sx / 2.0, sy / 2.0, 0.0])
            }
            ObjectKind::Hook => (
                [-sx / 2.0, -HOOK_RADIUS, -sz / 2.0],
                [sx / 2.0, sy - HOOK_RADIUS, sz / 2.0],
            ),
        }
    }

    /// The 8 corners of the local bounds, in the world.
    pub fn world_corners(&self) -> [[f64; 3]; 8] {
        let (lo, hi) = self.local_bounds();
        let mut out = [[0.0; 3]; 8];
        for (i, c) in out.iter_mut().enumerate() {
            let p = [
                if i & 1 == 0 { lo[0] } else { hi[0] },
                if i & 2 == 0 { lo[1] } else { hi[1] },
                if i & 4 == 0 { lo[2] } else { hi[2] },
            ];
            *c = self.pose.transform_point(p);
        }
        out
    }

    /// Lowest world z of the bounds.
    pub fn min_z(&self) -> f64 {
        self.world_corners()
            .iter()
            .map(|c| c[2])
            .fold(f64::INFINITY, f64::min)
    }

    /// Highest world z of the bounds.
    pub fn max_z(&self) -> f64 {
        self.world_corners()
            .iter()
            .map(|c| c[2])
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The 2-D footprint: the local xy bounds as a rectangle in the world's xy plane (4 corners, in order).
    /// An object tilted by more than about 45 degrees (`upright_dot < 0.7`) gets the xy bounding rectangle
    /// of its corners instead.
    pub fn footprint(&self) -> [[f64; 2]; 4] {
        if self.upright_dot() < 0.7 {
            let c = self.world_corners();
            let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
            for p in &c {
                for k in 0..2 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
            return [
                [lo[0], lo[1]],
                [hi[0], lo[1]],
                [hi[0], hi[1]],
                [lo[0], hi[1]],
            ];
        }
        let (lo, hi) = self.local_bounds();
        let z = lo[2];
        let local = [
            [lo[0], lo[1], z],
            [hi[0], lo[1], z],
            [hi[0], hi[1], z],
            [lo[0], hi[1], z],
        ];
        local.map(|p| {
            let w = self.pose.transform_point(p);
            [w[0], w[1]]
        })
    }

    /// The footprints of the object's parts: the hook's handle and head as two rectangles (its L shape),
    /// every other object's [`ObjectState::footprint`]; none for the table. A hook tilted by more than
    /// about 45 degrees gets its whole footprint.
    pub fn part_footprints(&self) -> Vec<[[f64; 2]; 4]> {
        match self.kind {
            ObjectKind::Table => Vec::new(),
            ObjectKind::Hook if self.upright_dot() >= 0.7 => {
                let (lo, hi) = self.local_bounds();
                let r = HOOK_RADIUS;
                let rect = |x0: f64, x1: f64, y0: f64, y1: f64| {
                    [[x0, y0], [x1, y0], [x1, y1], [x0, y1]].map(|[x, y]| {
                        let w = self.pose.transform_point([x, y, lo[2]]);
                        [w[0], w[1]]
                    })
                };
                vec![
                    rect(lo[0], hi[0], -r, r),
                    rect(hi[0] - 2.0 * r, hi[0], -r, hi[1]),
                ]
            }
            _ => vec![self.footprint()],
        }
    }

    /// `|local z axis . world z|`: 1 when upright (or upside down).
    pub fn upright_dot(&self) -> f64 {
        self.pose.rotate([0.0, 0.0, 1.0])[2].abs()
    }

    /// Horizontal distance of the object's frame from the robot base (the origin), metres.
    pub fn radius_xy(&self) -> f64 {
        self.pose.position[0].hypot(self.pose.position[1])
    }
}

/// What the gripper holds: the object and the object's pose in the gripper's frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grasp {
    /// The held object's name.
    pub object: String,
    /// `gripper_from_object`.
    pub gripper_from_object: Pose3,
}

/// The full scene: objects, the gripper, and the grasp (if any). Plain data; the simulator is (re)built
/// from it and extracts it again after every primitive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TableState {
    /// All objects, the table included, in a fixed order.
    pub objects: Vec<ObjectState>,
    /// World pose of the gripper's grasp point (between the fingertips); yaw about z only.
    pub gripper: Pose3,
    /// What the gripper holds.
    pub grasp: Option<Grasp>,
}

impl TableState {
    /// A state with the table, the given objects and the gripper at its home pose `(0.4, 0, 0.4)`.
    pub fn new(objects: impl IntoIterator<Item = ObjectState>) -> Self {
        let mut all = vec![ObjectState::table()];
        all.extend(objects.into_iter().filter(|o| o.kind != ObjectKind::Table));
        Self {
            objects: all,
            gripper: Pose3::from_xyz_yaw([0.4, 0.0, PRE_POSE_Z], 0.0),
            grasp: None,
        }
    }

    /// The object with this name.
    pub fn object(&self, name: &str) -> Option<&ObjectState> {
        self.objects.iter().find(|o| o.name == name)
    }

    /// Index of the object with this name.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.objects.iter().position(|o| o.name == name)
    }

    /// The held object's name.
    pub fn held(&self) -> Option<&str> {
        self.grasp.as_ref().map(|g| g.object.as_str())
    }

    /// Names of all objects, in order.
    pub fn names(&self) -> Vec<&str> {
        self.objects.iter().map(|o| o.name.as_str()).collect()
    }
}

/// Separating-axis test of two convex quadrilaterals (footprints).
pub(crate) fn rects_intersect(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> bool {
    for poly in [a, b] {
        for i in 0..4 {
            let p = poly[i];
            let q = poly[(i + 1) % 4];
            let axis = [q[1] - p[1], p[0] - q[0]];
            let proj = |r: &[[f64; 2]; 4]| {
                r.iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                        let d = v[0] * axis[0] + v[1] * axis[1];
                        (lo.min(d), hi.max(d))
                    })
            };
            let (a0, a1) = proj(a);
            let (b0, b1) = proj(b);
            if a1 <= b0 || b1 <= a0 {
                return false;
            }
        }
    }
    true
}

/// Whether `p` lies inside the simple polygon `poly` (crossing number; points on an edge may go either
/// way).
pub(crate) fn point_in_polygon(p: [f64; 2], poly: &[[f64; 2]]) -> bool {
    let mut inside = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if p[0] < x {
                inside = !inside;
            }
        }
    }
    inside
}

fn orient(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Whether the segments `p0 p1` and `q0 q1` cross or touch.
fn segments_intersect(p0: [f64; 2], p1: [f64; 2], q0: [f64; 2], q1: [f64; 2]) -> bool {
    let d1 = orient(q0, q1, p0);
    let d2 = orient(q0, q1, p1);
    let d3 = orient(p0, p1, q0);
    let d4 = orient(p0, p1, q1);
    if d1 * d2 < 0.0 && d3 * d4 < 0.0 {
        return true;
    }
    let on = |a: [f64; 2], b: [f64; 2], c: [f64; 2], d: f64| {
        d == 0.0
            && c[0] >= a[0].min(b[0])
            && c[0] <= a[0].max(b[0])
            && c[1] >= a[1].min(b[1])
            && c[1] <= a[1].max(b[1])
    };
    on(q0, q1, p0, d1) || on(q0, q1, p1, d2) || on(p0, p1, q0, d3) || on(p0, p1, q1, d4)
}

/// Whether the segment `a b` meets the simple polygon `poly` (crosses an edge or lies inside).
pub(crate) fn segment_hits_polygon(a: [f64; 2], b: [f64; 2], poly: &[[f64; 2]]) -> bool {
    let n = poly.len();
    point_in_polygon(a, poly)
        || point_in_polygon(b, poly)
        || (0..n).any(|i| segments_intersect(a, b, poly[i], poly[(i + 1) % n]))
}

fn point_segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let ab = [b[0] - a[0], b[1] - a[1]];
    let len2 = ab[0] * ab[0] + ab[1] * ab[1];
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - a[0] - t * ab[0]).hypot(p[1] - a[1] - t * ab[1])
}

/// Distance between two convex quadrilaterals (0 when they intersect).
pub(crate) fn rect_distance(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> f64 {
    if rects_intersect(a, b) {
        return 0.0;
    }
    let mut d = f64::INFINITY;
    for (p, q) in [(a, b), (b, a)] {
        for v in p {
            for i in 0..4 {
                d = d.min(point_segment_distance(*v, q[i], q[(i + 1) % 4]));
            }
        }
    }
    d
}

/// The rectangle grown by `margin` on every side (corners move outwards along both edge normals).
pub(crate) fn inflate(r: &[[f64; 2]; 4], margin: f64) -> [[f64; 2]; 4] {
    let c = [
        (r[0][0] + r[1][0] + r[2][0] + r[3][0]) / 4.0,
        (r[0][1] + r[1][1] + r[2][1] + r[3][1]) / 4.0,
    ];
    let ex = [r[1][0] - r[0][0], r[1][1] - r[0][1]];
    let ey = [r[3][0] - r[0][0], r[3][1] - r[0][1]];
    let lx = ex[0].hypot(ex[1]).max(1e-12);
    let ly = ey[0].hypot(ey[1]).max(1e-12);
    let ux = [ex[0] / lx, ex[1] / lx];
    let uy = [ey[0] / ly, ey[1] / ly];
    let hx = lx / 2.0 + margin;
    let hy = ly / 2.0 + margin;
    [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)].map(|(sx, sy)| {
        [
            c[0] + sx * hx * ux[0] + sy * hy * uy[0],
            c[1] + sx * hx * ux[1] + sy * hy * uy[1],
        ]
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_algebra_round_trips() {
        let a = Pose3::from_xyz_yaw([0.1, 0.2, 0.3], 0.7);
        let b = Pose3::from_xyz_yaw([-0.4, 0.05, 0.0], -1.2);
        let ab = a.compose(&b);
        let back = a.inverse().compose(&ab);
        assert!(back.distance_to(&b) < 1e-12 && back.angle_to(&b) < 1e-6);
        assert!((ab.yaw_rad() - (0.7 - 1.2)).abs() < 1e-12);
        let aa = a.axis_angle();
        assert!(aa[0].abs() < 1e-12 && (aa[2] - 0.7).abs() < 1e-12);
        for p in [a, b, ab, Pose3::IDENTITY] {
            let q = Pose3::from_axis_angle(p.position, p.axis_angle());
            assert!(
                q.distance_to(&p) < 1e-12 && q.angle_to(&p) < 1e-9,
                "{p:?} vs {q:?}"
            );
        }
    }

    #[test]
    fn footprints_intersect_by_separating_axes() {
        let a = ObjectState::named_box("red_box", 0.5, 0.0, 0.0, 0.0).unwrap();
        let b = ObjectState::named_box("blue_box", 0.54, 0.0, 0.0, 0.5).unwrap();
        let c = ObjectState::named_box("blue_box", 0.6, 0.0, 0.0, 0.0).unwrap();
        assert!(rects_intersect(&a.footprint(), &b.footprint()));
        assert!(!rects_intersect(&a.footprint(), &c.footprint()));
        assert!(!rects_intersect(
            &inflate(&a.footprint(), 0.04),
            &c.footprint()
        ));
        assert!(rects_intersect(
            &inflate(&a.footprint(), 0.06),
            &c.footprint()
        ));
        let rack = ObjectState::rack(0.44, -0.33, std::f64::consts::FRAC_PI_2);
        assert!((rack.min_z() - 0.0).abs() < 1e-12 && (rack.max_z() - 0.16).abs() < 1e-12);
    }
}
