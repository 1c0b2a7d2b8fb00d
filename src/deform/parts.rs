//! Parts outside the mask that move rigidly: the lower jaw's teeth, gums and tongue
//! (docs/method.md §3, "A jaw that turns").
//!
//! A jaw part turns about a hinge (a pivot and an axis, from the rig) by an angle that each frame
//! takes from the turn of the *driver* feature points about the same hinge, times a gain. A
//! rigid turn is not a blend of marker displacements, but it is an affine map, so it is one of
//! three *virtual* feature points: a triangle (the *cage*) in the plane through the pivot normal
//! to the axis, around the parts' projections onto it. Each part vertex gets the barycentric
//! coordinates of its projection as LBS weights on the three cage points (all in `[0, 1]`,
//! summing to 1), and each frame [`JawHinge::drive_into`] writes the cage points' displacements
//! under the turn after the markers' displacements. Since a turn about the axis moves every
//! point of a line parallel to the axis alike and barycentric coordinates reproduce affine
//! maps, the LBS then moves each part vertex exactly as the turn does (up to the weights'
//! 2⁻¹⁵ quantisation: a few µm). So every consumer of the weights — the LBS, the mesh16 sink's
//! [`super::MaskOffsets`], the fold checks — moves the parts with no other change, given the
//! longer displacement array.

use std::sync::Arc;

use glam::{DVec2, DVec3, Quat, Vec3};

use super::cluster::{
    with_extra_rows, with_eye_sockets, with_lid_followers, with_skirt, ClusterWeights,
};
use crate::retarget::LengthMismatch;
use crate::rig::{Mesh, Rig};

/// What moves beside the face mask ([`follow`]; the bridge's `[solver]` `jaw`, `lid_followers`,
/// `skirt_mm` in docs/bridge.md). An avatar without such parts is unchanged by them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Followers {
    /// The rig's `[jaw]` parts (lower teeth, gums, tongue) turn with the jaw
    /// ([`with_jaw`]). On by default.
    pub jaw: bool,
    /// With the jaw: the mouth socket follows the lip rims and, deeper, its lower half the jaw
    /// ([`socket`], over the rig's `[jaw] socket` depth). On by default.
    pub socket: bool,
    /// The upper lashes turn about the eyeball with the upper-lid marker ([`lid_turns`]). On by
    /// default.
    pub lid_turn: bool,
    /// Loose pieces on the eyelids (ICT's lid shells and lashes) follow the lid margin
    /// ([`with_lid_followers`]). Off by default.
    pub lid_followers: bool,
    /// The mouth and eye sockets follow the rims over this depth, metres (0 = off, the default;
    /// [`with_skirt`]).
    pub skirt: f32,
    /// The eye sockets follow the lid rims over this depth, metres ([`with_eye_sockets`]; 0 =
    /// off). [`EYE_SOCKET_DEPTH`] by default.
    pub eye_sockets: f32,
    /// The lids stop where the avatar's eye closes ([`super::LidStop`]: the upper lid never
    /// passes the lower one, however far the actor's lid travels). On by default. Not a part
    /// that follows: a stop on the lid points' displacements, found on this deformation.
    pub lid_stop: bool,
}

/// The default depth of [`Followers::eye_sockets`] (metres): docs/quality.md.
pub const EYE_SOCKET_DEPTH: f32 = 0.02;

impl Followers {
    /// The default: the jaw and the mouth socket.
    pub const DEFAULT: Followers = Followers {
        jaw: true,
        socket: true,
        lid_turn: true,
        lid_followers: false,
        skirt: 0.0,
        eye_sockets: EYE_SOCKET_DEPTH,
        lid_stop: true,
    };
    /// Nothing beside the mask (the deformation before session 6).
    pub const NONE: Followers = Followers {
        jaw: false,
        socket: false,
        lid_turn: false,
        lid_followers: false,
        skirt: 0.0,
        eye_sockets: 0.0,
        lid_stop: false,
    };
}

impl Default for Followers {
    fn default() -> Self {
        Followers::DEFAULT
    }
}

/// Extends an avatar's mask weights (feature point `j` = the avatar's `order[j]`) to what
/// `followers` turns on: the sockets ([`with_skirt`]), the rig's `[jaw]` parts ([`with_jaw`]; its
/// drivers that `order` leaves out do not drive it), the upper lashes' turns ([`lid_turns`]),
/// then the lid pieces ([`with_lid_followers`]). The hinges come back as one [`JawHinge`] (the
/// jaw's, the lids' chained after it) when any turns. Set-up only.
pub fn follow(
    avatar: &Rig,
    weights: &ClusterWeights,
    order: &[usize],
    followers: Followers,
) -> Result<(ClusterWeights, Option<JawHinge>), JawError> {
    let mut weights = with_skirt(&avatar.mesh, weights, followers.skirt);
    // Behind the lid rims is a socket only where the eyeball is a piece of its own (ICT); a
    // scan's eye surface (Lee Perry-Smith) spans the opening and would tear between the part
    // that follows the upper lid and the part that follows the lower one.
    if followers.eye_sockets > 0.0 && !eyeballs(avatar, &weights, order).is_empty() {
        weights = with_eye_sockets(
            &avatar.mesh,
            &weights,
            &avatar.vertex_tags,
            followers.eye_sockets,
        );
    }
    let rest: Vec<Vec3> = order
        .iter()
        .map(|&i| {
            avatar
                .feature_points
                .get(i)
                .map_or(Vec3::NAN, |f| f.position)
        })
        .collect();
    let mut hinges: Vec<JawHinge> = Vec::new();
    if let Some(parts) = avatar.jaw.as_ref().filter(|_| followers.jaw) {
        let drivers: Vec<u32> = parts
            .drivers
            .iter()
            .filter_map(|d| order.iter().position(|o| o == d).map(|j| j as u32))
            .collect();
        let socket = if followers.socket {
            socket(avatar, &weights, &parts.vertices, f64::from(parts.socket))
        } else {
            Socket::default()
        };
        let input = JawInput {
            vertices: &parts.vertices,
            pivot: parts.pivot,
            axis: parts.axis,
            drivers: &drivers,
            gain: parts.gain,
            socket: &socket,
        };
        let (w, hinge) = with_jaw(&avatar.mesh, &weights, &rest, input)?;
        weights = w;
        hinges.push(hinge);
    }
    let sockets = avatar.sockets;
    if followers.socket && avatar.jaw.is_none() && sockets.mouth > 0.0 && sockets.harmonic {
        weights = with_harmonic_fill(avatar, &weights, Cut::Mouth, f64::from(sockets.mouth));
    } else if followers.socket && avatar.jaw.is_none() && sockets.mouth > 0.0 {
        let s = rim_socket(
            avatar,
            &weights,
            &[],
            f64::from(sockets.mouth),
            Cut::Mouth,
            false,
        );
        weights = with_rim_followers(&weights, &s);
    }
    if followers.lid_turn {
        for lid in lid_turns(avatar, &weights, order) {
            let mut fp_rest = rest.clone();
            fp_rest.resize(weights.fp_count(), Vec3::ZERO);
            let input = JawInput {
                vertices: &lid.vertices,
                pivot: lid.centre,
                axis: Vec3::X,
                drivers: &[lid.driver],
                gain: 1.0,
                socket: &Socket::default(),
            };
            let (w, hinge) = with_jaw(&avatar.mesh, &weights, &fp_rest, input)?;
            weights = w;
            hinges.push(hinge);
        }
    }
    if followers.socket && sockets.eyes > 0.0 && sockets.harmonic {
        weights = with_harmonic_fill(avatar, &weights, Cut::Eyes, f64::from(sockets.eyes));
    } else if followers.socket && sockets.eyes > 0.0 {
        let s = rim_socket(
            avatar,
            &weights,
            &[],
            f64::from(sockets.eyes),
            Cut::Eyes,
            false,
        );
        weights = with_rim_followers(&weights, &s);
    }
    if followers.lid_followers {
        weights = with_lid_followers(&avatar.mesh, &weights, &avatar.vertex_tags);
    }
    let mut hinges = hinges.into_iter();
    let head = hinges.next().map(|mut h| {
        h.then = hinges.collect::<Vec<_>>().into();
        h
    });
    Ok((weights, head))
}

/// How far (metres) an eyeball piece's centroid may lie from its upper-lid feature point
/// ([`lid_turns`]; ICT: 15.9 mm).
const EYE_REACH: f32 = 0.025;

/// One eye's upper lashes for [`follow`] ([`lid_turns`]).
#[derive(Debug, Clone, PartialEq)]
pub struct LidTurn {
    /// The upper-lid feature point (index of the weights) whose turn about the centre turns them.
    pub driver: u32,
    /// The eyeball's centre (a sphere fitted to its pieces), metres.
    pub centre: Vec3,
    /// The lash vertices, ascending.
    pub vertices: Vec<u32>,
}

/// The upper lashes that turn with the lid (docs/method.md §3, "Lashes that turn"): for each
/// feature point of `order` tagged `upper_lid`, the eyeball is the closed pieces of the mesh
/// without weights whose centroid lies within [`EYE_REACH`] of it (a sphere is fitted to their
/// vertices), and its lashes are the open pieces without weights that touch mask vertices tagged
/// `upper_lid` (within [`super::cluster::LID_TOUCH`]) and none tagged `lower_lid`, nearer to
/// this feature point than to another upper-lid one. On ICT: 3 lash strips of 114 vertices per
/// eye about a 14.98 mm sphere; MediaPipe and Lee Perry-Smith have no eyeball pieces (none).
/// Set-up only.
pub fn lid_turns(avatar: &Rig, weights: &ClusterWeights, order: &[usize]) -> Vec<LidTurn> {
    use super::cluster::{loose_pieces, LID_TOUCH};
    use crate::rig::Tags;
    let mesh = &avatar.mesh;
    let lids = upper_lids(avatar, order);
    let pieces = loose_pieces(mesh, weights);
    if lids.is_empty() || avatar.vertex_tags.len() != mesh.positions.len() {
        return Vec::new();
    }
    let tagged = |t: Tags| -> Vec<Vec3> {
        weights
            .mask()
            .iter()
            .filter(|&&v| avatar.vertex_tags[v as usize].0 & t.0 != 0)
            .map(|&v| mesh.positions[v as usize])
            .collect()
    };
    let (upper, lower) = (tagged(Tags::UPPER_LID), tagged(Tags::LOWER_LID));
    let touches = |vs: &[u32], lid: &[Vec3]| {
        vs.iter().any(|&v| {
            let p = mesh.positions[v as usize];
            lid.iter().any(|&l| p.distance(l) <= LID_TOUCH)
        })
    };
    let centroid = |vs: &[u32]| {
        vs.iter()
            .map(|&v| mesh.positions[v as usize].as_dvec3())
            .sum::<DVec3>()
            / vs.len().max(1) as f64
    };
    let nearest = |c: DVec3| {
        lids.iter()
            .min_by(|a, b| {
                a.1.as_dvec3()
                    .distance_squared(c)
                    .total_cmp(&b.1.as_dvec3().distance_squared(c))
            })
            .map(|l| l.0)
    };
    let mut out = Vec::new();
    for (j, centre) in eyeballs_of(mesh, &pieces, &lids) {
        let mut vertices: Vec<u32> = pieces
            .iter()
            .filter(|p| {
                p.open
                    && touches(&p.vertices, &upper)
                    && !touches(&p.vertices, &lower)
                    && nearest(centroid(&p.vertices)) == Some(j)
            })
            .flat_map(|p| p.vertices.iter().copied())
            .collect();
        if vertices.is_empty() {
            continue;
        }
        vertices.sort_unstable();
        out.push(LidTurn {
            driver: j,
            centre: centre.as_vec3(),
            vertices,
        });
    }
    out
}

/// The feature points of `order` tagged `upper_lid` (weights index, neutral position).
fn upper_lids(avatar: &Rig, order: &[usize]) -> Vec<(u32, Vec3)> {
    use crate::rig::Tags;
    order
        .iter()
        .enumerate()
        .filter_map(|(j, &i)| avatar.feature_points.get(i).map(|f| (j as u32, f)))
        .filter(|(_, f)| f.tags.0 & Tags::UPPER_LID.0 != 0 && f.position.is_finite())
        .map(|(j, f)| (j, f.position))
        .collect()
}

/// The eyeballs of `avatar` ([`lid_turns`]): per upper-lid feature point of `order` (weights
/// index), the centre of the sphere fitted to the closed pieces without weights whose centroid
/// lies within [`EYE_REACH`] of it (radius 5-30 mm). Empty on MediaPipe and Lee Perry-Smith.
/// Set-up only.
pub fn eyeballs(avatar: &Rig, weights: &ClusterWeights, order: &[usize]) -> Vec<(u32, DVec3)> {
    let lids = upper_lids(avatar, order);
    if lids.is_empty() {
        return Vec::new();
    }
    let pieces = super::cluster::loose_pieces(&avatar.mesh, weights);
    eyeballs_of(&avatar.mesh, &pieces, &lids)
}

fn eyeballs_of(
    mesh: &Mesh,
    pieces: &[super::cluster::LoosePiece],
    lids: &[(u32, Vec3)],
) -> Vec<(u32, DVec3)> {
    let centroid = |vs: &[u32]| {
        vs.iter()
            .map(|&v| mesh.positions[v as usize].as_dvec3())
            .sum::<DVec3>()
            / vs.len().max(1) as f64
    };
    lids.iter()
        .filter_map(|&(j, at)| {
            let eye: Vec<DVec3> = pieces
                .iter()
                .filter(|p| {
                    !p.open && centroid(&p.vertices).distance(at.as_dvec3()) < f64::from(EYE_REACH)
                })
                .flat_map(|p| {
                    p.vertices
                        .iter()
                        .map(|&v| mesh.positions[v as usize].as_dvec3())
                })
                .collect();
            let (centre, radius) = fit_sphere(&eye)?;
            (0.005..0.03).contains(&radius).then_some((j, centre))
        })
        .collect()
}

/// The least-squares sphere through `p` (`|p|² = 2 c·p + k`): centre and radius; `None` for
/// fewer than 10 points or a degenerate fit.
fn fit_sphere(p: &[DVec3]) -> Option<(DVec3, f64)> {
    if p.len() < 10 {
        return None;
    }
    let o = p.iter().sum::<DVec3>() / p.len() as f64;
    let mut a = [[0f64; 5]; 4];
    for q in p {
        let q = *q - o;
        let r = [2.0 * q.x, 2.0 * q.y, 2.0 * q.z, 1.0];
        let y = q.length_squared();
        for (row, ri) in a.iter_mut().zip(r) {
            for (x, rj) in row.iter_mut().zip(r) {
                *x += ri * rj;
            }
            row[4] += ri * y;
        }
    }
    // Gauss-Jordan with partial pivoting on the 4 x 4 normal equations.
    for i in 0..4 {
        let m = (i..4).max_by(|&x, &y| a[x][i].abs().total_cmp(&a[y][i].abs()))?;
        a.swap(i, m);
        if a[i][i].abs() < 1e-30 {
            return None;
        }
        let pivot = a[i];
        for (_, row) in a.iter_mut().enumerate().filter(|(j, _)| *j != i) {
            let f = row[i] / pivot[i];
            for (x, p) in row.iter_mut().zip(pivot) {
                *x -= f * p;
            }
        }
    }
    let x: [f64; 4] = std::array::from_fn(|i| a[i][4] / a[i][i]);
    let c = DVec3::new(x[0], x[1], x[2]);
    let r2 = x[3] + c.length_squared();
    (c.is_finite() && r2 > 0.0).then(|| (c + o, r2.sqrt()))
}

/// Virtual feature points a [`JawHinge`] adds (the cage's corners).
pub const JAW_CAGE: usize = 3;

/// At most this many driver feature points.
pub const MAX_JAW_DRIVERS: usize = 8;

/// The largest turn (radians) the jaw is given: 50°, beyond a human jaw's ~40° opening, so a wild
/// marker cannot spin the teeth round the head.
pub const MAX_JAW_TURN: f32 = 0.872_664_6;

/// The jaw of a rig, for [`with_jaw`] (plain, independent of the rig file).
#[derive(Debug, Clone, Copy)]
pub struct JawInput<'a> {
    /// The vertices that turn with the jaw.
    pub vertices: &'a [u32],
    /// A point of the hinge axis (metres).
    pub pivot: Vec3,
    /// The hinge's direction; a positive (right-handed) turn opens the mouth.
    pub axis: Vec3,
    /// Feature points (indices of the weights) whose turn gives the jaw's.
    pub drivers: &'a [u32],
    /// The jaw turns `gain` times the drivers' turn.
    pub gain: f32,
    /// The mouth socket, moving with the lip rims and the jaw ([`socket`]; empty = still).
    pub socket: &'a Socket,
}

/// Why a jaw could not be set up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JawError {
    /// No driver, more than [`MAX_JAW_DRIVERS`], or one that is not a feature point.
    Drivers { count: usize },
    /// A driver on the hinge axis (it cannot turn about it) or a non-finite pivot, axis or
    /// gain.
    Degenerate,
    /// A jaw vertex that is not in the mesh.
    VertexOutOfRange { vertex: u32 },
}

impl std::fmt::Display for JawError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            JawError::Drivers { count } => write!(
                f,
                "the jaw needs 1 to {MAX_JAW_DRIVERS} driver feature points, got {count} (or one that is not a feature point)"
            ),
            JawError::Degenerate => write!(
                f,
                "the jaw's hinge is degenerate (a driver on the axis, or a non-finite pivot, axis or gain)"
            ),
            JawError::VertexOutOfRange { vertex } => {
                write!(f, "jaw vertex {vertex} is not in the mesh")
            }
        }
    }
}

impl std::error::Error for JawError {}

/// The per-frame part of a jaw: the hinge, the drivers and the cage ([`with_jaw`] builds it),
/// and the mouth socket's virtual points when it follows. Cheap to clone (the socket's rows are
/// shared): the solver and every mesh16 sink hold one.
#[derive(Debug, Clone, PartialEq)]
pub struct JawHinge {
    /// Index of the first cage point in the displacements (= the markers' feature points).
    first: usize,
    count: usize,
    drivers: [u32; MAX_JAW_DRIVERS],
    /// The drivers' rest positions from the pivot, projected onto the hinge plane.
    rest: [Vec3; MAX_JAW_DRIVERS],
    axis: Vec3,
    gain: f32,
    /// The cage's corners from the pivot, in the hinge plane.
    cage: [Vec3; JAW_CAGE],
    /// The mouth socket's virtual points, after the cage's.
    socket: Option<Arc<SocketDrive>>,
    /// Hinges driven after this one (the lids' after the jaw's, [`follow`]), each with its
    /// virtual points after the previous one's.
    then: Arc<[JawHinge]>,
}

/// The socket's virtual points ([`JawHinge::drive_into`]): the jaw's *pair* (two points from
/// the pivot in the hinge plane whose turns give, by two non-negative weights, the turn of any
/// socket vertex: the turn is linear in the position from the pivot and the socket lies in the
/// wedge between them), then one point per rim anchor, the blend of that mask vertex's slots
/// (less the jaw's turn at it, for the lower rim's).
#[derive(Debug, Clone, PartialEq)]
struct SocketDrive {
    pair: [Vec3; 2],
    /// Slots per anchor.
    k: usize,
    /// `k` `(displacement index, weight)` per anchor, the upper rim's then the lower rim's;
    /// every index is before the anchors'.
    slots: Vec<(u32, f32)>,
    /// The lower rim's anchors at rest, from the pivot (their share of the turn is taken off).
    lower: Vec<Vec3>,
}

impl SocketDrive {
    fn len(&self) -> usize {
        2 + self.slots.len() / self.k.max(1)
    }
}

impl JawHinge {
    /// The displacements' length [`JawHinge::drive_into`] needs: the feature points, the cage
    /// (and socket), then the chained hinges' points.
    pub fn fp_count(&self) -> usize {
        self.then.last().unwrap_or(self).own_count()
    }

    fn own_count(&self) -> usize {
        self.first + JAW_CAGE + self.socket.as_ref().map_or(0, |s| s.len())
    }

    /// The hinges chained after this one ([`follow`]: the lids' turns after the jaw's).
    pub fn then(&self) -> &[JawHinge] {
        &self.then
    }

    /// Index of the first cage point in the displacements (the feature points before it).
    pub fn first(&self) -> usize {
        self.first
    }

    /// The jaw's turn (radians, 0 = rest) for the feature-point displacements `d` (their first
    /// [`JawHinge::first`] entries): the drivers' least-squares turn about the hinge, times the
    /// gain, clamped to `0 ..= MAX_JAW_TURN` (a jaw does not close past its bite). Non-finite
    /// displacements give 0.
    pub fn turn(&self, d: &[Vec3]) -> f32 {
        let (mut s, mut c) = (0f32, 0f32);
        for (&i, &u) in self.drivers[..self.count]
            .iter()
            .zip(&self.rest[..self.count])
        {
            let di = d.get(i as usize).copied().unwrap_or(Vec3::ZERO);
            let v = u + di - self.axis * self.axis.dot(di);
            s += self.axis.dot(u.cross(v));
            c += u.dot(v);
        }
        let t = s.atan2(c) * self.gain;
        if t.is_finite() {
            t.clamp(0.0, MAX_JAW_TURN)
        } else {
            0.0
        }
    }

    /// Writes the cage points' displacements (entries `first .. first + 3` of `d`) for the turn
    /// of the feature points' displacements before them, then the socket's (the jaw's pair and
    /// the rim anchors, when it follows), then the chained hinges' ([`JawHinge::then`]), and
    /// returns this hinge's turn. Per frame: no allocation.
    pub fn drive_into(&self, d: &mut [Vec3]) -> Result<f32, LengthMismatch> {
        LengthMismatch::check("jaw displacements", self.fp_count(), d.len())?;
        let t = self.drive_own(d);
        for h in self.then.iter() {
            h.drive_own(d);
        }
        Ok(t)
    }

    fn drive_own(&self, d: &mut [Vec3]) -> f32 {
        let t = self.turn(d);
        let q = Quat::from_axis_angle(self.axis, t);
        for (o, &p) in d[self.first..].iter_mut().zip(&self.cage) {
            *o = q * p - p;
        }
        if let Some(s) = &self.socket {
            let base = self.first + JAW_CAGE;
            for (o, &p) in d[base..].iter_mut().zip(&s.pair) {
                *o = q * p - p;
            }
            let rows = s.slots.chunks_exact(s.k.max(1));
            let upper = rows.len() - s.lower.len();
            for (j, row) in rows.enumerate() {
                let mut sum = Vec3::ZERO;
                for &(i, w) in row {
                    sum += d.get(i as usize).copied().unwrap_or(Vec3::ZERO) * w;
                }
                if let Some(&p) = j.checked_sub(upper).and_then(|l| s.lower.get(l)) {
                    sum -= q * p - p;
                }
                if let Some(o) = d.get_mut(base + 2 + j) {
                    *o = sum;
                }
            }
        }
        t
    }
}

/// At most this many rim anchors ([`Socket::anchors`]): with the markers, the cage and the jaw's
/// pair they must fit the LBS's one-byte feature-point indices (256).
pub const MAX_SOCKET_ANCHORS: usize = 160;

/// How far (metres, over the mesh's edges) the mouth socket is searched for from the lip rims.
const SOCKET_REACH: f64 = 0.15;

/// The steepness of the socket's split between the lips ([`socket`]): the lower share is 0 where
/// `d_u / (d_u + d_l) ≤ ¼` and 1 where it is ≥ ¾. With the plain ratio (1) a socket vertex 1 mm
/// from the lower rim took 8 % of the upper lip's motion, lagged its rim by 2 mm at jaw-open and
/// folded 14 triangles of the lip's lining; 2 and 3 fold none (docs/quality.md).
const SOCKET_SPLIT: f64 = 2.0;

/// One mouth-socket vertex of a [`Socket`]: its motion is `upper.1` times the displacement of
/// `Socket::upper[upper.0]` (a mask vertex of the upper lip's inner rim), plus `lower.1` times
/// that of `Socket::lower[lower.0]` less the jaw's turn at it (the lower rim's motion relative to
/// the jaw), plus `jaw` times the jaw's turn at the vertex.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SocketVertex {
    pub vertex: u32,
    pub upper: (u32, f32),
    pub lower: (u32, f32),
    pub jaw: f32,
}

/// The mouth socket's motion ([`socket`]): the rim anchors (mask vertices on the lips' inner
/// rims, whose displacements become virtual feature points each frame) and the socket's rows.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Socket {
    /// Mask vertices of the upper rim (the corners included), ascending.
    pub upper: Vec<u32>,
    /// Mask vertices of the lower rim (the corners included), ascending.
    pub lower: Vec<u32>,
    pub rows: Vec<SocketVertex>,
}

impl Socket {
    fn anchors(&self) -> usize {
        self.upper.len() + self.lower.len()
    }
}

/// Where the mouth socket goes (docs/method.md §3, "The mouth socket"): every vertex outside
/// `weights`' mask and the jaw `parts` reached over the mesh's edges (through such vertices) from
/// the lips' inner rim is a socket vertex. The rim (the mask vertices with an edge to the socket)
/// is cut at its two corners (the rim vertices leftmost and rightmost) into the upper and the
/// lower chain (by their `upper_lip` / `lower_lip` tags, else by height). With `d_u`, `d_l` the
/// path lengths over the socket to the nearest vertex of either chain, `σ = S(2 (r − ½) + ½)`
/// for `r = d_u / (d_u + d_l)` and the smoothstep `S(x) = 3x² − 2x³` on `[0, 1]` (0 near the
/// upper rim, 1 near the lower: [`SOCKET_SPLIT`]) and `f(d) = (1 − (d/depth)²)²` (0 past
/// `depth`), a socket
/// vertex `v` moves as
///
/// `(1 − σ) f(d_u) · U(u) + σ f(d_l) · (L(l) − J(l)) + σ · J(v)`
///
/// with `U(u)`, `L(l)` the displacements of its nearest upper and lower rim vertices and `J(p)`
/// the jaw's turn at `p`: along the upper rim the socket moves with the upper lip, along the
/// lower rim as if fixed to the lower lip and turned with the jaw (no seam), and deeper its
/// lower half turns with the jaw and its upper half stays with the skull, as ICT's truth does. Vertices
/// that would not move are left out. Empty when there is no tagged lip rim or `depth` is not
/// positive. Set-up only.
pub fn socket(avatar: &Rig, weights: &ClusterWeights, parts: &[u32], depth: f64) -> Socket {
    rim_socket(avatar, weights, parts, depth, Cut::Mouth, true)
}

/// Which cut between two rims a [`rim_socket`] follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cut {
    /// Between the lips (`upper_lip` / `lower_lip` rims): the mouth socket.
    Mouth,
    /// Between the lids (`upper_lid` / `lower_lid` rims), each eye apart: the eye sockets.
    Eyes,
}

impl Cut {
    /// The tags of its upper and its lower rim.
    fn tags(self) -> (crate::rig::Tags, crate::rig::Tags) {
        use crate::rig::Tags;
        match self {
            Cut::Mouth => (Tags::UPPER_LIP, Tags::LOWER_LIP),
            Cut::Eyes => (Tags::UPPER_LID, Tags::LOWER_LID),
        }
    }
}

/// [`socket`] for either cut, with the jaw (`turns`: deeper, the lower half turns with the jaw)
/// or without (a rig with no `[jaw]`, and the eyes: `J = 0`, so the socket follows its rims over
/// `depth` and is still beyond). The rim is cut into its upper and lower chain for each piece of
/// the socket apart (connected over the socket's own edges: one per eye), at that piece's
/// leftmost and rightmost rim vertex. Set-up only.
pub fn rim_socket(
    avatar: &Rig,
    weights: &ClusterWeights,
    parts: &[u32],
    depth: f64,
    cut: Cut,
    turns: bool,
) -> Socket {
    use crate::rig::Tags;
    let (upper_tag, lower_tag) = cut.tags();
    let mesh = &avatar.mesh;
    let nv = mesh.positions.len();
    if avatar.vertex_tags.len() != nv || depth.is_nan() || depth <= 0.0 {
        return Socket::default();
    }
    let mut taken = vec![false; nv];
    for &v in weights.mask().iter().chain(parts) {
        if let Some(t) = taken.get_mut(v as usize) {
            *t = true;
        }
    }
    let in_mask = |v: u32| weights.of_vertex(v).is_some();
    let adj = vertex_adjacency(mesh);
    let pos = |v: u32| mesh.positions[v as usize].as_dvec3();
    // Multi-source search over the free (outside) vertices from `sources` (mask vertices): the
    // path length and the source each free vertex is nearest to.
    let reach = |sources: &[u32], limit: f64| {
        reach_over(&adj, mesh, sources, |w| !taken[w as usize], limit)
    };
    let lip = upper_tag.union(lower_tag);
    let tagged = |v: u32, t: Tags| avatar.vertex_tags[v as usize].0 & t.0 != 0;
    let seeds: Vec<u32> = weights
        .mask()
        .iter()
        .copied()
        .filter(|&v| tagged(v, lip))
        .collect();
    let (found, _) = reach(&seeds, SOCKET_REACH);
    let free = |v: u32| found[v as usize].is_finite();
    // The rim: mask vertices with an edge to the socket.
    let rim: Vec<u32> = weights
        .mask()
        .iter()
        .copied()
        .filter(|&v| adj[v as usize].iter().any(|&w| free(w)))
        .collect();
    // With the jaw the rim vertices become virtual feature points: at most MAX_SOCKET_ANCHORS.
    if rim.len() < 3 || (turns && rim.len() + 2 > MAX_SOCKET_ANCHORS) {
        return Socket::default();
    }
    // The socket's pieces (over its own edges), and each rim vertex's (its first free neighbour's).
    let mut part_of = vec![u32::MAX; nv];
    let mut count = 0u32;
    for v in 0..nv as u32 {
        if !free(v) || part_of[v as usize] != u32::MAX {
            continue;
        }
        let mut stack = vec![v];
        part_of[v as usize] = count;
        while let Some(a) = stack.pop() {
            for &b in &adj[a as usize] {
                if free(b) && part_of[b as usize] == u32::MAX {
                    part_of[b as usize] = count;
                    stack.push(b);
                }
            }
        }
        count += 1;
    }
    let rim_part = |v: u32| {
        adj[v as usize]
            .iter()
            .filter(|&&w| free(w))
            .map(|&w| part_of[w as usize])
            .min()
            .unwrap_or(u32::MAX)
    };
    let (mut upper, mut lower) = (Vec::new(), Vec::new());
    for p in 0..count {
        let rim: Vec<u32> = rim.iter().copied().filter(|&v| rim_part(v) == p).collect();
        let Some((u, l)) = chains(
            &rim,
            &adj,
            &pos,
            &|v, t| tagged(v, t),
            (upper_tag, lower_tag),
        ) else {
            continue;
        };
        upper.extend(u);
        lower.extend(l);
    }
    if upper.len() < 3
        || lower.len() < 3
        || (turns && upper.len() + lower.len() > MAX_SOCKET_ANCHORS)
    {
        return Socket::default();
    }
    upper.sort_unstable();
    lower.sort_unstable();
    let (du, fu) = reach(&upper, SOCKET_REACH);
    let (dl, fl) = reach(&lower, SOCKET_REACH);
    let anchor = |chain: &[u32], v: u32| chain.binary_search(&v).map_or(0, |i| i as u32);
    let falloff = |d: f64| {
        let u = d / depth;
        if u < 1.0 {
            (1.0 - u * u) * (1.0 - u * u)
        } else {
            0.0
        }
    };
    let split = |r: f64| {
        let x = ((r - 0.5) * SOCKET_SPLIT + 0.5).clamp(0.0, 1.0);
        x * x * (3.0 - 2.0 * x)
    };
    let rows = (0..nv as u32)
        .filter(|&v| free(v) && !in_mask(v))
        .filter_map(|v| {
            let (u, l) = (du[v as usize], dl[v as usize]);
            let sigma = match (u.is_finite(), l.is_finite()) {
                (true, true) if u + l > 0.0 => split(u / (u + l)),
                (true, false) => 0.0,
                (false, true) => 1.0,
                _ => return None,
            };
            let wu = if u.is_finite() {
                ((1.0 - sigma) * falloff(u)) as f32
            } else {
                0.0
            };
            let (wl, wj) = if l.is_finite() {
                (
                    (sigma * falloff(l)) as f32,
                    if turns { sigma as f32 } else { 0.0 },
                )
            } else {
                (0.0, 0.0)
            };
            (wu + wl + wj > 1e-4).then(|| SocketVertex {
                vertex: v,
                upper: (anchor(&upper, fu[v as usize]), wu),
                lower: (anchor(&lower, fl[v as usize]), wl),
                jaw: wj,
            })
        })
        .collect();
    Socket { upper, lower, rows }
}

/// The mesh's vertex adjacency over its triangles' edges (each list ascending, no vertex its own
/// neighbour; triangles with a vertex out of range are skipped).
fn vertex_adjacency(mesh: &Mesh) -> Vec<Vec<u32>> {
    let nv = mesh.positions.len();
    let mut adj: Vec<Vec<u32>> = vec![Vec::new(); nv];
    for t in &mesh.triangles {
        if t.iter().any(|&v| v as usize >= nv) {
            continue;
        }
        for e in 0..3 {
            let (a, b) = (t[e], t[(e + 1) % 3]);
            if a != b {
                adj[a as usize].push(b);
                adj[b as usize].push(a);
            }
        }
    }
    for a in &mut adj {
        a.sort_unstable();
        a.dedup();
    }
    adj
}

/// Multi-source search from `sources` over the vertices `open` lets in (the sources themselves
/// are not entered): per vertex the path length over the mesh's edges, below `limit` (else
/// infinite), and the source it is nearest to (`u32::MAX` for none).
fn reach_over(
    adj: &[Vec<u32>],
    mesh: &Mesh,
    sources: &[u32],
    open: impl Fn(u32) -> bool,
    limit: f64,
) -> (Vec<f64>, Vec<u32>) {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    let nv = adj.len();
    let pos = |v: u32| mesh.positions[v as usize].as_dvec3();
    let mut dist = vec![f64::INFINITY; nv];
    let mut from = vec![u32::MAX; nv];
    let mut heap = BinaryHeap::new();
    for &s in sources {
        for &w in &adj[s as usize] {
            let d = pos(s).distance(pos(w));
            if open(w) && d < dist[w as usize] && d < limit {
                dist[w as usize] = d;
                from[w as usize] = s;
                heap.push(Reverse((d.to_bits(), w)));
            }
        }
    }
    while let Some(Reverse((bits, v))) = heap.pop() {
        let d = f64::from_bits(bits);
        if d > dist[v as usize] {
            continue;
        }
        for &w in &adj[v as usize] {
            let nd = d + pos(v).distance(pos(w));
            if open(w) && nd < dist[w as usize] && nd < limit {
                dist[w as usize] = nd;
                from[w as usize] = from[v as usize];
                heap.push(Reverse((nd.to_bits(), w)));
            }
        }
    }
    (dist, from)
}

/// One piece's rim cut into its upper and its lower chain ([`rim_socket`]): the rim's pieces
/// (over rim-to-rim edges) once its leftmost and rightmost vertices (the corners, in both chains)
/// are taken out, each to the chain whose tag most of it carries (else by height). `None` when
/// either chain has fewer than 3 vertices.
fn chains(
    rim: &[u32],
    adj: &[Vec<u32>],
    pos: &impl Fn(u32) -> DVec3,
    tagged: &impl Fn(u32, crate::rig::Tags) -> bool,
    (upper_tag, lower_tag): (crate::rig::Tags, crate::rig::Tags),
) -> Option<(Vec<u32>, Vec<u32>)> {
    let by_x = |a: &&u32, b: &&u32| pos(**a).x.total_cmp(&pos(**b).x);
    let (Some(&left), Some(&right)) = (rim.iter().min_by(by_x), rim.iter().max_by(by_x)) else {
        return None;
    };
    // The chains: the rim's pieces (over rim-to-rim edges) once the corners are taken out.
    let mut piece = vec![u32::MAX; adj.len()];
    let mut pieces: Vec<Vec<u32>> = Vec::new();
    for &r in rim {
        if r == left || r == right || piece[r as usize] != u32::MAX {
            continue;
        }
        let id = pieces.len() as u32;
        let mut stack = vec![r];
        let mut members = Vec::new();
        piece[r as usize] = id;
        while let Some(v) = stack.pop() {
            members.push(v);
            for &w in &adj[v as usize] {
                if w != left
                    && w != right
                    && piece[w as usize] == u32::MAX
                    && rim.binary_search(&w).is_ok()
                {
                    piece[w as usize] = id;
                    stack.push(w);
                }
            }
        }
        pieces.push(members);
    }
    let corner_y = 0.5 * (pos(left).y + pos(right).y);
    let is_upper = |members: &[u32]| {
        let up = members.iter().filter(|&&v| tagged(v, upper_tag)).count();
        let lo = members.iter().filter(|&&v| tagged(v, lower_tag)).count();
        if up != lo {
            up > lo
        } else {
            members.iter().map(|&v| pos(v).y - corner_y).sum::<f64>() > 0.0
        }
    };
    let (mut upper, mut lower) = (vec![left, right], vec![left, right]);
    if pieces.len() >= 2 {
        for members in &pieces {
            if is_upper(members) {
                upper.extend_from_slice(members);
            } else {
                lower.extend_from_slice(members);
            }
        }
    } else {
        // One piece (the rim is not a clean loop): vertex by vertex.
        for members in &pieces {
            for &v in members {
                if is_upper(&[v]) {
                    upper.push(v);
                } else {
                    lower.push(v);
                }
            }
        }
    }
    (upper.len() >= 3 && lower.len() >= 3).then_some((upper, lower))
}

/// Extends `weights` with a jaw: the parts' vertices (those not already in the mask) get the
/// barycentric weights of the cage (module docs), on [`JAW_CAGE`] feature points numbered after
/// the weights' own. `fp_rest` are the weights' feature points at rest (for the drivers).
/// Set-up only (allocates).
pub fn with_jaw(
    mesh: &Mesh,
    weights: &ClusterWeights,
    fp_rest: &[Vec3],
    jaw: JawInput<'_>,
) -> Result<(ClusterWeights, JawHinge), JawError> {
    let n = weights.fp_count();
    let count = jaw.drivers.len();
    if count == 0
        || count > MAX_JAW_DRIVERS
        || fp_rest.len() != n
        || jaw.drivers.iter().any(|&i| i as usize >= n)
    {
        return Err(JawError::Drivers { count });
    }
    if !(jaw.pivot.is_finite()
        && jaw.axis.is_finite()
        && jaw.axis.length() > 1e-6
        && jaw.gain.is_finite()
        && jaw.gain > 0.0)
    {
        return Err(JawError::Degenerate);
    }
    if let Some(&vertex) = jaw
        .vertices
        .iter()
        .find(|&&v| v as usize >= mesh.positions.len())
    {
        return Err(JawError::VertexOutOfRange { vertex });
    }
    let axis = jaw.axis.as_dvec3().normalize();
    let pivot = jaw.pivot.as_dvec3();
    let e1 = axis.any_orthonormal_vector();
    let e2 = axis.cross(e1);
    let plane = |p: DVec3| DVec2::new((p - pivot).dot(e1), (p - pivot).dot(e2));
    let mut drivers = [0u32; MAX_JAW_DRIVERS];
    let mut rest = [Vec3::ZERO; MAX_JAW_DRIVERS];
    for (j, &i) in jaw.drivers.iter().enumerate() {
        let u = plane(fp_rest[i as usize].as_dvec3());
        if !(u.is_finite() && u.length() > 1e-4) {
            return Err(JawError::Degenerate);
        }
        drivers[j] = i;
        rest[j] = (e1 * u.x + e2 * u.y).as_vec3();
    }
    let mut vertices: Vec<u32> = jaw
        .vertices
        .iter()
        .copied()
        .filter(|&v| weights.of_vertex(v).is_none())
        .collect();
    vertices.sort_unstable();
    vertices.dedup();
    // The cage: a triangle around the parts' projections with 1 cm to spare: base below the box
    // reaching half its width past either side, apex twice its height above the base.
    let (mut lo, mut hi) = (DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY));
    for &v in &vertices {
        let p = plane(mesh.positions[v as usize].as_dvec3());
        lo = lo.min(p);
        hi = hi.max(p);
    }
    if vertices.is_empty() {
        (lo, hi) = (DVec2::ZERO, DVec2::ZERO);
    }
    let (lo, hi) = (lo - 0.01, hi + 0.01);
    let (w, h) = (hi.x - lo.x, hi.y - lo.y);
    let corners = [
        DVec2::new(lo.x - 0.5 * w, lo.y),
        DVec2::new(hi.x + 0.5 * w, lo.y),
        DVec2::new(0.5 * (lo.x + hi.x), lo.y + 2.0 * h),
    ];
    let [a, b, c] = corners;
    let area = (b - a).perp_dot(c - a);
    let first = n as u32;
    let mut rows: Vec<Row> = vertices
        .iter()
        .map(|&v| {
            let p = plane(mesh.positions[v as usize].as_dvec3());
            let la = (b - p).perp_dot(c - p) / area;
            let lb = (c - p).perp_dot(a - p) / area;
            let lc = 1.0 - la - lb;
            let slots = [la, lb, lc]
                .iter()
                .enumerate()
                .map(|(j, &l)| (first + j as u32, l.clamp(0.0, 1.0) as f32))
                .collect();
            (v, slots)
        })
        .collect();
    let socket = socket_drive(mesh, weights, &vertices, (pivot, e1, e2), jaw.socket).map(
        |(drive, socket_rows)| {
            rows.extend(socket_rows);
            rows.sort_unstable_by_key(|r| r.0);
            Arc::new(drive)
        },
    );
    let extra = socket.as_ref().map_or(0, |s| s.len());
    let hinge = JawHinge {
        first: n,
        count,
        drivers,
        rest,
        axis: axis.as_vec3(),
        gain: jaw.gain,
        cage: corners.map(|q| (e1 * q.x + e2 * q.y).as_vec3()),
        socket,
        then: Arc::new([]),
    };
    Ok((with_extra_rows(weights, JAW_CAGE + extra, &rows), hinge))
}

/// Extends `weights` with a socket that follows its rims and no jaw ([`rim_socket`] with `turns`
/// false: the eye sockets, the mouth socket of a rig without `[jaw]`), with no virtual point:
/// each socket vertex's row is `upper.1` times its upper rim vertex's weights plus `lower.1`
/// times its lower rim vertex's, summed per feature point, of which the `k` largest are kept
/// (scaled to the same sum). Where the split gives one rim all of it (every socket vertex but a
/// band in the middle) it moves exactly as that rim vertex, times the falloff. Set-up only.
pub fn with_rim_followers(weights: &ClusterWeights, socket: &Socket) -> ClusterWeights {
    let k = weights.k();
    let ok = |v: u32| (v as usize) < weights.vertex_count() && weights.of_vertex(v).is_none();
    if socket.rows.is_empty() || !socket.rows.iter().all(|r| ok(r.vertex)) {
        return weights.clone();
    }
    let mut rows: Vec<Row> = Vec::with_capacity(socket.rows.len());
    for r in &socket.rows {
        let mut slots: Vec<(u32, f32)> = Vec::with_capacity(2 * k);
        for (chain, (at, share)) in [(&socket.upper, r.upper), (&socket.lower, r.lower)] {
            let Some((idx, w)) = chain.get(at as usize).and_then(|&a| weights.of_vertex(a)) else {
                continue;
            };
            for (&i, &x) in idx.iter().zip(w) {
                let x = x * share;
                if x <= 0.0 {
                    continue;
                }
                match slots.iter_mut().find(|s| s.0 == i) {
                    Some(s) => s.1 += x,
                    None => slots.push((i, x)),
                }
            }
        }
        if !keep_k_at_sum(&mut slots, k) {
            continue;
        }
        rows.push((r.vertex, slots));
    }
    rows.sort_unstable_by_key(|r| r.0);
    with_extra_rows(weights, 0, &rows)
}

/// Conjugate-gradient iterations at most per feature point ([`with_harmonic_fill`]).
const FILL_ITERATIONS: usize = 2000;

/// A pocket's triangles lower than this (metres, the altitude on the longest edge) and wholly
/// outside the mask move as one ([`with_harmonic_fill`]): Lee Perry-Smith's bag has such slivers
/// (0.04 mm high) at its mouth corners, which turned over in about half the frames that folded.
pub const POCKET_SLIVER: f64 = 5e-5;

/// How far above the mouth pocket's lowest point (metres) its floor reaches: the vertices that
/// keep the lower rim's mean row ([`with_harmonic_fill`]). Lee Perry-Smith: 5 vertices, 40 mm
/// below its rims (a larger floor folded more: its lowest quarter, 101 vertices, 4 folds on the
/// fold test's frames against 2, and its mouth corners stretched 5 % more).
pub const POCKET_FLOOR: f64 = 1e-3;

/// Extends `weights` with the cut the mask leaves between two rims (`cut`; a rig without `[jaw]`)
/// filled *harmonically* (docs/method.md §3, "Cuts without a jaw"): every vertex outside the mask
/// reached over the mesh outside it from the cut's tagged rims within `depth` (path length,
/// metres) gets, per feature point, the weight that is the mean of its neighbours' (each edge
/// weighted by its inverse length), the mask vertices around the cut keeping theirs and the
/// vertices beyond `depth` staying still (0): the smoothest blend of *every* rim vertex around
/// it, not of its nearest upper and lower one ([`rim_socket`]). For cuts that are pockets (Lee
/// Perry-Smith's lip crease and the bag behind its lips, its lid lines, which also touch the
/// mask's hidden, still parts behind the lids): there the nearest-rim split tears where the upper
/// and lower chains meet and folds the pocket. Seam duplicates (zero-length edges) share one
/// value, and so do the corners of a sliver wholly outside the mask (altitude under
/// [`POCKET_SLIVER`]: it cannot turn over if its corners move as one). The mouth's pocket also
/// has a floor: its vertices within [`POCKET_FLOOR`] of its lowest point keep the lower rim's
/// mean row, as the floor of a mouth goes with the jaw (left to the rims alone, it took their
/// mean, half the lower lip's drop, and the pocket's inner face behind the lower lip turned
/// over at jaw-open). Each row keeps its `k` largest weights less the next largest (continuous
/// where its set of `k` changes), scaled to the row's sum. Set-up only (a conjugate-gradient
/// solve per feature point over the cut's vertices).
pub fn with_harmonic_fill(
    avatar: &Rig,
    weights: &ClusterWeights,
    cut: Cut,
    depth: f64,
) -> ClusterWeights {
    let (upper_tag, lower_tag) = cut.tags();
    let mesh = &avatar.mesh;
    let nv = mesh.positions.len();
    if avatar.vertex_tags.len() != nv || depth.is_nan() || depth <= 0.0 {
        return weights.clone();
    }
    let in_mask = |v: u32| weights.of_vertex(v).is_some();
    let pos = |v: u32| mesh.positions[v as usize].as_dvec3();
    let adj = vertex_adjacency(mesh);
    // Seam duplicates: one class per position (union over zero-length edges).
    let mut class: Vec<u32> = (0..nv as u32).collect();
    fn root(class: &mut [u32], mut v: u32) -> u32 {
        while class[v as usize] != v {
            class[v as usize] = class[class[v as usize] as usize];
            v = class[v as usize];
        }
        v
    }
    fn join(class: &mut [u32], v: u32, w: u32) {
        let (a, b) = (root(class, v), root(class, w));
        if a != b {
            class[a.max(b) as usize] = a.min(b);
        }
    }
    for v in 0..nv as u32 {
        for &w in &adj[v as usize] {
            if pos(v) == pos(w) {
                join(&mut class, v, w);
            }
        }
    }
    // Slivers wholly outside the mask: their corners share one value.
    for t in &mesh.triangles {
        let (a, b, c) = (pos(t[0]), pos(t[1]), pos(t[2]));
        let longest = a.distance(b).max(b.distance(c)).max(c.distance(a));
        let low = (b - a).cross(c - a).length() < POCKET_SLIVER * longest;
        if longest > 0.0 && low && !t.iter().any(|&v| in_mask(v)) {
            for &w in &t[1..] {
                join(&mut class, t[0], w);
            }
        }
    }
    for v in 0..nv as u32 {
        class[v as usize] = root(&mut class, v);
    }
    // The cut: outside vertices reached from the tagged rims within `depth` (path length).
    let tagged = |v: u32| avatar.vertex_tags[v as usize].0 & upper_tag.union(lower_tag).0 != 0;
    let seeds: Vec<u32> = weights
        .mask()
        .iter()
        .copied()
        .filter(|&v| tagged(v))
        .collect();
    let (dist, _) = reach_over(&adj, mesh, &seeds, |w| !in_mask(w), depth);
    // Unknowns: the classes of reached vertices with no mask member; a class with one is fixed
    // to that member's row.
    let mut fixed: Vec<Option<u32>> = vec![None; nv];
    for &v in weights.mask() {
        let c = class[v as usize] as usize;
        if fixed[c].is_none() {
            fixed[c] = Some(v);
        }
    }
    let k = weights.k();
    let (floor, floor_row) = match cut {
        Cut::Mouth => pocket_floor(
            avatar,
            weights,
            &adj,
            &dist,
            &class,
            &fixed,
            (upper_tag, lower_tag),
        ),
        Cut::Eyes => (vec![false; nv], Vec::new()),
    };
    let mut unknown = vec![u32::MAX; nv];
    let mut classes: Vec<u32> = Vec::new();
    for v in 0..nv as u32 {
        let c = class[v as usize];
        if dist[v as usize].is_finite()
            && fixed[c as usize].is_none()
            && !floor[c as usize]
            && unknown[c as usize] == u32::MAX
        {
            unknown[c as usize] = classes.len() as u32;
            classes.push(c);
        }
    }
    let n = classes.len();
    if n == 0 {
        return weights.clone();
    }
    // The system, per unknown: its diagonal, its unknown neighbours and its fixed ones (edge
    // weights 1 / length, summed over the class's members).
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); n];
    for v in 0..nv as u32 {
        let u = unknown[class[v as usize] as usize];
        if u != u32::MAX {
            members[u as usize].push(v);
        }
    }
    let mut diag = vec![0f64; n];
    let mut off: Vec<Vec<(u32, f64)>> = vec![Vec::new(); n];
    let mut rhs_of: Vec<Vec<(u32, f64)>> = vec![Vec::new(); n];
    // Per unknown, the summed edge weights to the floor (whose row is `floor_row`).
    let mut to_floor = vec![0f64; n];
    for (i, ms) in members.iter().enumerate() {
        for &v in ms {
            for &w in &adj[v as usize] {
                let cw = class[w as usize];
                if cw == classes[i] {
                    continue;
                }
                let c = 1.0 / pos(v).distance(pos(w)).max(1e-6);
                diag[i] += c;
                if let Some(m) = fixed[cw as usize] {
                    rhs_of[i].push((m, c));
                } else if floor[cw as usize] {
                    to_floor[i] += c;
                } else if unknown[cw as usize] != u32::MAX {
                    off[i].push((unknown[cw as usize], c));
                }
                // Else: outside and beyond `depth`, still (0).
            }
        }
    }
    let fps: Vec<u32> = {
        let mut f: Vec<u32> = rhs_of
            .iter()
            .flatten()
            .filter_map(|&(m, _)| weights.of_vertex(m))
            .flat_map(|(idx, w)| idx.iter().zip(w).filter(|p| *p.1 > 0.0).map(|p| *p.0))
            .collect();
        f.extend(floor_row.iter().map(|s| s.0));
        f.sort_unstable();
        f.dedup();
        f
    };
    let apply = |x: &[f64], out: &mut [f64]| {
        for i in 0..n {
            let mut s = diag[i] * x[i];
            for &(j, c) in &off[i] {
                s -= c * x[j as usize];
            }
            out[i] = s;
        }
    };
    let mut field: Vec<Vec<f64>> = Vec::with_capacity(fps.len());
    let (mut r, mut z, mut p, mut q) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    for &f in &fps {
        let on_floor: f64 = floor_row
            .iter()
            .filter(|s| s.0 == f)
            .map(|s| f64::from(s.1))
            .sum();
        let b: Vec<f64> = rhs_of
            .iter()
            .zip(&to_floor)
            .map(|(row, &c_floor)| {
                c_floor * on_floor
                    + row
                        .iter()
                        .map(|&(m, c)| {
                            let (idx, w) = weights.of_vertex(m).unwrap_or((&[], &[]));
                            c * idx
                                .iter()
                                .zip(w)
                                .filter(|p| *p.0 == f)
                                .map(|p| f64::from(*p.1))
                                .sum::<f64>()
                        })
                        .sum::<f64>()
            })
            .collect();
        // Jacobi-preconditioned conjugate gradients from x = b / diag.
        let mut x: Vec<f64> = b.iter().zip(&diag).map(|(b, d)| b / d).collect();
        apply(&x, &mut q);
        for i in 0..n {
            r[i] = b[i] - q[i];
            z[i] = r[i] / diag[i];
            p[i] = z[i];
        }
        let norm_b = b.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-300);
        let mut rz: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
        for _ in 0..FILL_ITERATIONS {
            if r.iter().map(|v| v * v).sum::<f64>().sqrt() <= 1e-9 * norm_b {
                break;
            }
            apply(&p, &mut q);
            let pq: f64 = p.iter().zip(&q).map(|(a, b)| a * b).sum();
            if pq <= 0.0 {
                break;
            }
            let alpha = rz / pq;
            for i in 0..n {
                x[i] += alpha * p[i];
                r[i] -= alpha * q[i];
                z[i] = r[i] / diag[i];
            }
            let rz_new: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
            let beta = rz_new / rz;
            rz = rz_new;
            for i in 0..n {
                p[i] = z[i] + beta * p[i];
            }
        }
        field.push(x);
    }
    let mut rows: Vec<Row> = Vec::new();
    for v in 0..nv as u32 {
        if floor[class[v as usize] as usize] && !in_mask(v) {
            rows.push((v, floor_row.clone()));
        }
    }
    for (i, ms) in members.iter().enumerate() {
        let mut slots: Vec<(u32, f32)> = fps
            .iter()
            .zip(&field)
            .map(|(&f, x)| (f, x[i].clamp(0.0, 1.0) as f32))
            .filter(|s| s.1 > 0.0)
            .collect();
        // Continuous where the row's set of k changes (a plain cut jumped by 0.02 between Lee
        // Perry-Smith's lip-corner vertices 0.4 mm apart; docs/quality.md, session 10).
        if !keep_k_at_sum(&mut slots, k) {
            continue;
        }
        for &v in ms {
            if !in_mask(v) {
                rows.push((v, slots.clone()));
            }
        }
    }
    rows.sort_unstable_by_key(|r| r.0);
    with_extra_rows(weights, 0, &rows)
}

/// The mouth pocket's floor for [`with_harmonic_fill`]: per class (of `class`), whether it lies
/// in the pocket (reached, `dist` finite, not `fixed` to a mask row) within [`POCKET_FLOOR`] of
/// the pocket's lowest point (below the rims' mean height), and the row it keeps: the mean of
/// the lower rim's rows (the mask vertices tagged `lower` next to the pocket), cut to the
/// weights' `k` as the fill's rows are. No floor when the pocket has no lower and upper rim or
/// does not reach below them.
fn pocket_floor(
    avatar: &Rig,
    weights: &ClusterWeights,
    adj: &[Vec<u32>],
    dist: &[f64],
    class: &[u32],
    fixed: &[Option<u32>],
    (upper, lower): (crate::rig::Tags, crate::rig::Tags),
) -> (Vec<bool>, Vec<(u32, f32)>) {
    let nv = adj.len();
    let y = |v: u32| f64::from(avatar.mesh.positions[v as usize].y);
    let none = || (vec![false; nv], Vec::new());
    let in_pocket = |v: u32| {
        weights.of_vertex(v).is_none()
            && dist[v as usize].is_finite()
            && fixed[class[v as usize] as usize].is_none()
    };
    let (mut heights, mut sides) = (0.0, [0usize; 2]);
    let mut sum: std::collections::BTreeMap<u32, f64> = Default::default();
    for &v in weights.mask() {
        let t = avatar.vertex_tags[v as usize].0;
        let side = match (t & lower.0 != 0, t & upper.0 != 0) {
            (true, _) => 1,
            (false, true) => 0,
            _ => continue,
        };
        if !adj[v as usize].iter().any(|&w| in_pocket(w)) {
            continue;
        }
        sides[side] += 1;
        heights += y(v);
        if side == 1 {
            let (idx, w) = weights.of_vertex(v).unwrap_or((&[], &[]));
            for (&i, &x) in idx.iter().zip(w) {
                *sum.entry(i).or_default() += f64::from(x);
            }
        }
    }
    if sides[0] == 0 || sides[1] == 0 {
        return none();
    }
    let mid = heights / (sides[0] + sides[1]) as f64;
    let lowest = (0..nv as u32)
        .filter(|&v| in_pocket(v))
        .map(|v| y(v) - mid)
        .fold(0.0, f64::min);
    if lowest >= 0.0 {
        return none();
    }
    let mut row: Vec<(u32, f32)> = sum
        .iter()
        .map(|(&i, &x)| (i, (x / sides[1] as f64) as f32))
        .filter(|s| s.1 > 0.0)
        .collect();
    if !keep_k_at_sum(&mut row, weights.k()) {
        return none();
    }
    let mut floor = vec![false; nv];
    for v in 0..nv as u32 {
        if in_pocket(v) && y(v) - mid < lowest + POCKET_FLOOR {
            floor[class[v as usize] as usize] = true;
        }
    }
    (floor, row)
}

/// Keeps a row's `k` largest weights less the `(k+1)`-th
/// ([`super::cluster::keep_k_largest`]), scaled back to the row's sum; `false` (the row is
/// dropped) when next to nothing is kept. Set-up only.
fn keep_k_at_sum(slots: &mut Vec<(u32, f32)>, k: usize) -> bool {
    let total: f32 = slots.iter().map(|s| s.1).sum();
    let kept = super::cluster::keep_k_largest(slots, k);
    if kept <= 1e-6 {
        return false;
    }
    for s in slots.iter_mut() {
        s.1 *= total / kept;
    }
    true
}

/// A mesh vertex's weight row: `(feature point, weight)` slots.
type Row = (u32, Vec<(u32, f32)>);

/// The socket's virtual points and rows for [`with_jaw`]: `None` when it has no rows, its
/// vertices are already weighted or jaw parts (`parts`), or they do not lie in a wedge narrower
/// than 160° seen along the hinge (then no pair of points gives their turn by non-negative
/// weights). Its virtual points are numbered after the weights' feature points and the cage.
fn socket_drive(
    mesh: &Mesh,
    weights: &ClusterWeights,
    parts: &[u32],
    (pivot, e1, e2): (DVec3, DVec3, DVec3),
    socket: &Socket,
) -> Option<(SocketDrive, Vec<Row>)> {
    let nv = mesh.positions.len();
    let k = weights.k();
    let ok = |v: u32| {
        (v as usize) < nv && weights.of_vertex(v).is_none() && parts.binary_search(&v).is_err()
    };
    if socket.rows.is_empty()
        || !socket.rows.iter().all(|r| ok(r.vertex))
        || socket.rows.windows(2).any(|w| w[0].vertex >= w[1].vertex)
        || socket.anchors() > MAX_SOCKET_ANCHORS
        || socket.rows.iter().any(|r| {
            r.upper.0 as usize >= socket.upper.len() || r.lower.0 as usize >= socket.lower.len()
        })
    {
        return None;
    }
    let mut slots = Vec::with_capacity(socket.anchors() * k);
    for &a in socket.upper.iter().chain(&socket.lower) {
        let (idx, w) = weights.of_vertex(a)?;
        slots.extend(idx.iter().copied().zip(w.iter().copied()));
    }
    let first = weights.fp_count() as u32 + JAW_CAGE as u32;
    let lower_first = first + 2 + socket.upper.len() as u32;
    let plane = |p: DVec3| DVec2::new((p - pivot).dot(e1), (p - pivot).dot(e2));
    let lower = socket
        .lower
        .iter()
        .map(|&a| {
            let p = plane(mesh.positions[a as usize].as_dvec3());
            (e1 * p.x + e2 * p.y).as_vec3()
        })
        .collect();
    // The wedge (seen along the hinge) around the socket's vertices, 5° to spare each side.
    let at: Vec<DVec2> = socket
        .rows
        .iter()
        .map(|r| plane(mesh.positions[r.vertex as usize].as_dvec3()))
        .collect();
    let mean = at.iter().map(|p| p.normalize_or_zero()).sum::<DVec2>();
    if mean.length() < 1e-9 {
        return None;
    }
    let angle = |p: DVec2| mean.angle_to(p);
    let (lo, hi) = at
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &p| {
            let t = angle(p);
            (lo.min(t), hi.max(t))
        });
    let margin = 5f64.to_radians();
    let (lo, hi) = (lo - margin, hi + margin);
    if hi - lo >= 160f64.to_radians() || hi.is_nan() || lo.is_nan() {
        return None;
    }
    let m = mean.normalize();
    let (a, b) = (
        DVec2::from_angle(hi).rotate(m),
        DVec2::from_angle(lo).rotate(m),
    );
    // p = α a + β b, α, β ≥ 0 in the wedge.
    let det = a.perp_dot(b);
    let coeffs: Vec<(f64, f64)> = at
        .iter()
        .map(|&p| (p.perp_dot(b) / det, a.perp_dot(p) / det))
        .collect();
    let scale = coeffs.iter().fold(1e-3f64, |s, &(x, y)| s.max(x).max(y)) * 1.001;
    let (pa, pb) = (a * scale, b * scale);
    let pair = [pa, pb].map(|q| (e1 * q.x + e2 * q.y).as_vec3());
    let rows = socket
        .rows
        .iter()
        .zip(&coeffs)
        .map(|(r, &(x, y))| {
            let jaw = f64::from(r.jaw);
            let slots = vec![
                (first + 2 + r.upper.0, r.upper.1),
                (lower_first + r.lower.0, r.lower.1),
                (first, (jaw * (x / scale).max(0.0)) as f32),
                (first + 1, (jaw * (y / scale).max(0.0)) as f32),
            ];
            (r.vertex, slots)
        })
        .collect();
    Some((
        SocketDrive {
            pair,
            k,
            slots,
            lower,
        },
        rows,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::deform::Lbs;

    /// A box of points behind two "skin" feature points, turned by the hinge: the LBS over the
    /// cage moves every part vertex as the rotation does.
    #[test]
    fn the_cage_turns_the_parts_rigidly() {
        let mut positions = vec![Vec3::new(0.0, -0.05, 0.1), Vec3::new(0.0, 0.05, 0.1)];
        for i in 0..50 {
            let f = i as f32;
            positions.push(Vec3::new(
                0.03 * (f * 0.37).sin(),
                -0.04 + 0.001 * f,
                0.05 + 0.02 * (f * 0.11).cos(),
            ));
        }
        let mesh = Mesh {
            positions,
            triangles: vec![],
        };
        let weights =
            ClusterWeights::from_parts(52, 2, 4, vec![0, 1], vec![0; 8], vec![0.0; 8]).unwrap();
        let parts: Vec<u32> = (2..52).collect();
        let pivot = Vec3::new(0.0, 0.0, 0.01);
        let (w, hinge) = with_jaw(
            &mesh,
            &weights,
            &mesh.positions[..2],
            JawInput {
                vertices: &parts,
                pivot,
                axis: Vec3::X,
                drivers: &[0],
                gain: 1.0,
                socket: &Socket::default(),
            },
        )
        .unwrap();
        assert_eq!(w.fp_count(), 2 + JAW_CAGE);
        assert_eq!(w.mask().len(), 52);
        assert!(w.weights().iter().all(|&x| (0.0..=1.0).contains(&x)));
        let lbs = Lbs::new(&mesh.positions, &w).unwrap();
        // The chin (feature point 0) turns 20° about +X through the pivot: down and back.
        let turn = 20f32.to_radians();
        let q = Quat::from_axis_angle(Vec3::X, turn);
        let chin = mesh.positions[0];
        let mut d = vec![Vec3::ZERO; hinge.fp_count()];
        d[0] = q * (chin - pivot) + pivot - chin;
        assert!(d[0].y < 0.0 && d[0].z < 0.0, "{:?}", d[0]);
        let got = hinge.drive_into(&mut d).unwrap();
        assert!((got - turn).abs() < 1e-5, "{got}");
        let mut out = vec![Vec3::ZERO; 52];
        lbs.deform_into(&d, &mut out).unwrap();
        for (v, (o, &p)) in out.iter().zip(&mesh.positions).enumerate().skip(2) {
            let want = q * (p - pivot) + pivot;
            assert!(o.distance(want) < 5e-6, "{v}: {o:?} {want:?}");
        }
        // Closing past the bite is clamped to rest, and garbage gives rest.
        d[0] = -d[0];
        assert_eq!(hinge.drive_into(&mut d).unwrap(), 0.0);
        d[0] = Vec3::NAN;
        assert_eq!(hinge.drive_into(&mut d).unwrap(), 0.0);
        assert!(d[2..].iter().all(|x| *x == Vec3::ZERO));
        assert!(hinge.drive_into(&mut d[..3]).is_err());
    }

    /// The socket's rows through the LBS: each socket vertex moves by its share of the upper
    /// anchor's displacement, of the lower anchor's less the jaw's turn at it, and of the jaw's
    /// turn at the vertex itself (the jaw's pair), all to the weights' quantisation.
    #[test]
    fn the_socket_moves_with_its_anchors_and_the_jaw() {
        let mut positions = vec![Vec3::new(0.0, 0.01, 0.1), Vec3::new(0.0, -0.05, 0.1)];
        for i in 0..8 {
            let f = i as f32;
            positions.push(Vec3::new(0.01 * f, -0.02 - 0.005 * f, 0.06 + 0.004 * f));
        }
        positions.push(Vec3::new(0.0, -0.04, 0.05));
        let mesh = Mesh {
            positions,
            triangles: vec![],
        };
        let weights = ClusterWeights::from_parts(
            11,
            2,
            4,
            vec![0, 1],
            vec![0, 0, 0, 0, 1, 1, 1, 1],
            vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
        )
        .unwrap();
        let rows: Vec<SocketVertex> = (2..10)
            .map(|v| SocketVertex {
                vertex: v,
                upper: (0, 0.1 * (v - 2) as f32),
                lower: (0, 0.6),
                jaw: 0.9 - 0.1 * (v - 2) as f32,
            })
            .collect();
        let socket = Socket {
            upper: vec![0],
            lower: vec![1],
            rows: rows.clone(),
        };
        let pivot = Vec3::new(0.0, 0.0, 0.01);
        let (w, hinge) = with_jaw(
            &mesh,
            &weights,
            &mesh.positions[..2],
            JawInput {
                vertices: &[10],
                pivot,
                axis: Vec3::X,
                drivers: &[1],
                gain: 1.0,
                socket: &socket,
            },
        )
        .unwrap();
        // The markers, the cage, the jaw's pair, one upper and one lower anchor.
        assert_eq!(hinge.fp_count(), 2 + JAW_CAGE + 2 + 2);
        assert_eq!(w.mask(), (0..11).collect::<Vec<u32>>().as_slice());
        assert_eq!(w.k(), 4);
        let lbs = Lbs::new(&mesh.positions, &w).unwrap();
        // The lower anchor drives the jaw: down and back, and a little more than the turn.
        let q = Quat::from_axis_angle(Vec3::X, 15f32.to_radians());
        let p1 = mesh.positions[1];
        let mut d = vec![Vec3::ZERO; hinge.fp_count()];
        d[0] = Vec3::new(0.001, 0.002, -0.003);
        d[1] = q * (p1 - pivot) + pivot - p1 + Vec3::new(0.0, -0.004, 0.001);
        let got = hinge.drive_into(&mut d).unwrap();
        assert!(got > 0.2 && got < 0.4, "{got}");
        let q = Quat::from_axis_angle(Vec3::X, got);
        let turn = |p: Vec3| q * (p - pivot) + pivot - p;
        let mut out = vec![Vec3::ZERO; 11];
        lbs.deform_into(&d, &mut out).unwrap();
        for r in &rows {
            let p = mesh.positions[r.vertex as usize];
            let want = p
                + d[0] * r.upper.1
                + (d[1] - turn(mesh.positions[1])) * r.lower.1
                + turn(p) * r.jaw;
            let o = out[r.vertex as usize];
            assert!(o.distance(want) < 1e-5, "{}: {o:?} {want:?}", r.vertex);
        }
        assert!(out[10].distance(mesh.positions[10] + turn(mesh.positions[10])) < 5e-6);
        // A socket vertex that is a jaw part is refused: the socket is left out.
        let (w2, h2) = with_jaw(
            &mesh,
            &weights,
            &mesh.positions[..2],
            JawInput {
                vertices: &[2, 10],
                pivot,
                axis: Vec3::X,
                drivers: &[1],
                gain: 1.0,
                socket: &socket,
            },
        )
        .unwrap();
        assert_eq!(h2.fp_count(), 2 + JAW_CAGE);
        assert_eq!(w2.mask(), &[0, 1, 2, 10]);
    }

    /// A shipped rig and its mask's default weights.
    fn shipped(name: &str) -> (Rig, ClusterWeights) {
        use crate::deform::{cluster, ClusterInput, ClusterOptions};
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let rig = Rig::load(&root.join(format!("configs/rigs/{name}.toml"))).unwrap();
        let fpv = rig.fp_vertices();
        let w = cluster(
            ClusterInput {
                mesh: &rig.mesh,
                fp_vertices: &fpv,
                mask: &rig.mask,
                vertex_tags: &rig.vertex_tags,
                fp_tags: &rig.fp_tags,
                stable: &rig.stable,
            },
            ClusterOptions::default(),
        )
        .unwrap();
        (rig, w)
    }

    /// MediaPipe's eye contours (the cuts its mask leaves between the lids, 16 vertices an eye):
    /// one socket piece per eye, each cut at its own corners into an upper and a lower chain;
    /// without the jaw, every contour vertex moves as the blend of its two rim vertices' weights.
    #[test]
    fn the_eye_cuts_follow_their_lids_without_a_jaw() {
        let (rig, w) = shipped("mediapipe");
        let s = rim_socket(&rig, &w, &[], 0.02, Cut::Eyes, false);
        let contour: Vec<u32> = (0..468u32)
            .filter(|&v| !rig.in_mask[v as usize] && rig.mesh.positions[v as usize].y > 0.0)
            .collect();
        assert_eq!(contour.len(), 32);
        let rows: Vec<u32> = s.rows.iter().map(|r| r.vertex).collect();
        assert_eq!(rows, contour);
        assert!(s.rows.iter().all(|r| r.jaw == 0.0));
        // Each chain has rim vertices on both eyes; an upper-margin vertex (386, above 374)
        // follows the upper rim, the lower one the lower.
        for chain in [&s.upper, &s.lower] {
            assert!(chain
                .iter()
                .any(|&v| rig.mesh.positions[v as usize].x > 0.0));
            assert!(chain
                .iter()
                .any(|&v| rig.mesh.positions[v as usize].x < 0.0));
        }
        let row = |v: u32| *s.rows.iter().find(|r| r.vertex == v).unwrap();
        assert!(
            row(386).upper.1 > 0.9 && row(386).lower.1 < 0.05,
            "{:?}",
            row(386)
        );
        assert!(
            row(374).lower.1 > 0.9 && row(374).upper.1 < 0.05,
            "{:?}",
            row(374)
        );
        // The mouth's cut is not the eyes'; with the jaw's turn off, no row turns.
        let mouth = rim_socket(&rig, &w, &[], 0.04, Cut::Mouth, false);
        assert_eq!(mouth.rows.len(), 20);
        let f = with_rim_followers(&w, &s);
        assert_eq!(f.fp_count(), w.fp_count());
        assert_eq!(f.mask().len(), w.mask().len() + 32);
        // Through the LBS: a contour vertex that one rim gives nearly everything moves as that
        // rim vertex times its share (to 0.1 mm: its row keeps its k largest less the
        // (k+1)-th, the other rim's largest, 0.04 mm here).
        let lbs = Lbs::new(&rig.mesh.positions, &f).unwrap();
        let mut d = vec![Vec3::ZERO; f.fp_count()];
        let lid = rig.fp_index("UpperLidL").unwrap();
        d[lid] = Vec3::new(0.0, -0.009, 0.0);
        let mut out = vec![Vec3::ZERO; 468];
        lbs.deform_into(&d, &mut out).unwrap();
        let moved = |v: u32| out[v as usize] - rig.mesh.positions[v as usize];
        let r = row(386);
        let want = moved(s.upper[r.upper.0 as usize]) * r.upper.1;
        assert!(
            moved(386).distance(want) < 1e-4,
            "{:?} {want:?}",
            moved(386)
        );
        assert!(moved(386).y < -0.005);
        assert!(moved(374).length() < 0.2 * moved(386).length());
        assert_eq!(with_rim_followers(&w, &Socket::default()), w);
    }

    /// Lee Perry-Smith's pockets (its lip crease and the bag behind its lips, its closed lid
    /// lines) filled harmonically: every vertex of each gets a row, a convex blend of the rims'
    /// (weights in [0, 1], sums within the rims'), and one that sits on a rim vertex's seam copy
    /// or beside it moves nearly as that rim vertex.
    #[test]
    fn the_pockets_are_filled_harmonically() {
        let (rig, w) = shipped("lee_perry_smith");
        assert!(rig.sockets.harmonic && rig.jaw.is_none());
        let mouth = with_harmonic_fill(&rig, &w, Cut::Mouth, f64::from(rig.sockets.mouth));
        let eyes = with_harmonic_fill(&rig, &w, Cut::Eyes, f64::from(rig.sockets.eyes));
        assert_eq!(mouth.mask().len() - w.mask().len(), 857);
        assert_eq!(eyes.mask().len() - w.mask().len(), 222 + 183);
        assert_eq!(mouth.fp_count(), w.fp_count());
        let sum =
            |x: &ClusterWeights, v: u32| x.of_vertex(v).map_or(0.0, |(_, w)| w.iter().sum::<f32>());
        for f in [&mouth, &eyes] {
            for &v in f.mask() {
                let (_, ws) = f.of_vertex(v).unwrap();
                assert!(ws.iter().all(|x| (0.0..=1.0).contains(x)), "{v}: {ws:?}");
                assert!(sum(f, v) <= 1.0 + 1e-4, "{v}");
            }
        }
        // Beside a rim: the mouth's fill vertices next to a mask vertex are within 0.25 of its
        // weight sum (the lip rims' sums are 1 in the middle of the lips).
        let mut worst = 0f32;
        for t in &rig.mesh.triangles {
            for e in 0..3 {
                let (a, b) = (t[e], t[(e + 1) % 3]);
                if rig.in_mask[a as usize]
                    && !rig.in_mask[b as usize]
                    && mouth.of_vertex(b).is_some()
                {
                    worst = worst.max((sum(&mouth, a) - sum(&mouth, b)).abs());
                }
            }
        }
        assert!(worst < 0.25, "{worst}");
        // No cut, no depth: unchanged.
        assert_eq!(with_harmonic_fill(&rig, &w, Cut::Mouth, 0.0), w);
    }

    /// The mouth pocket's floor keeps the lower rim's mean row (not the rims' mean, which
    /// dropped it half as far as the lower lip), and a pocket's slivers move as one.
    #[test]
    fn the_mouth_pocket_has_a_floor_and_its_slivers_move_as_one() {
        let (rig, w) = shipped("lee_perry_smith");
        let mouth = with_harmonic_fill(&rig, &w, Cut::Mouth, f64::from(rig.sockets.mouth));
        let y = |v: u32| rig.mesh.positions[v as usize].y;
        let filled: Vec<u32> = mouth
            .mask()
            .iter()
            .copied()
            .filter(|&v| !rig.in_mask[v as usize])
            .collect();
        let lowest = filled.iter().map(|&v| y(v)).fold(f32::INFINITY, f32::min);
        let floor: Vec<u32> = filled
            .iter()
            .copied()
            .filter(|&v| f64::from(y(v) - lowest) < POCKET_FLOOR)
            .collect();
        assert_eq!(floor, [5650, 5651, 5659, 5660, 5666]);
        let lower_lip_c = rig
            .feature_points
            .iter()
            .position(|f| f.name == "LowerLipC")
            .unwrap() as u32;
        let share = |v: u32| {
            let (i, x) = mouth.of_vertex(v).unwrap();
            i.iter()
                .zip(x)
                .filter(|p| *p.0 == lower_lip_c)
                .map(|p| *p.1)
                .sum::<f32>()
        };
        for &v in &floor {
            assert_eq!(mouth.of_vertex(v), mouth.of_vertex(floor[0]), "{v}");
            // The lower rim's mean: LowerLipC 0.47 of it, the sides 0.23 and 0.21.
            assert!(share(v) > 0.4, "{v}: {}", share(v));
        }
        // A sliver 0.04 mm high at the left mouth corner, wholly in the pocket.
        let sliver = [2309u32, 2311, 2310];
        assert!(sliver.iter().all(|&v| !rig.in_mask[v as usize]));
        for &v in &sliver[1..] {
            assert_eq!(mouth.of_vertex(v), mouth.of_vertex(sliver[0]), "{v}");
        }
    }
}
