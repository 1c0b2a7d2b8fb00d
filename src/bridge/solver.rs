//! The bridge's [`Solver`]: actor markers → stabilised actor feature points → RBF → avatar
//! feature points → LBS → deformed avatar mask vertices.
//!
//! # Set-up ([`BridgeSolver::new`], may allocate)
//! * The two rigs are matched **by feature-point name**: every actor feature point must exist on
//!   the avatar and the other way round, else [`SetupError::FeaturePointNames`] names both files
//!   and the names missing on each side. Internally everything is indexed in the *actor's*
//!   feature-point order (the decoder writes actor feature-point indices into
//!   [`Marker::slot`](crate::pipeline::Marker)); the avatar's feature points are permuted into that
//!   order once. [`BridgeSolver::fp_names`] gives the order of [`SolvedFrame::points`].
//! * S0 = the actor rig's neutral feature points, T0 = the avatar's (both metres, Y-up, as the rig
//!   loader delivers them). The head [`Stabilizer`] is built on S0 with the actor's `stable`
//!   points (Kabsch, see [`crate::retarget::stabilize`]); the RBF space transform (paper Eq. 2–4,
//!   with or without the affine term) is fitted S0 → T0.
//! * The avatar's face mask is clustered around its feature points ([`crate::deform::cluster`];
//!   variant and falloff from [`SolverOptions`]) and an [`Lbs`] deformer (paper Eq. 5) is built.
//!   [`BridgeSolver::points_only`] keeps none of it (its mask is empty and it never deforms,
//!   for bridges whose outputs read neither vertices nor weights,
//!   [`crate::bridge::BridgeConfig::needs_deformer`]) but the lids' stop
//!   ([`Followers::lid_stop`], found on the deformer, so its points are the mesh mode's); with
//!   the stop off it skips the clustering, most of the set-up's time.
//!
//! Stabiliser and RBF are used as two separate stages instead of through
//! [`crate::retarget::Retargeter`] because the gap policy below acts *between* them.
//!
//! # One frame ([`Solver::solve_into`], no allocation)
//! 1. Markers → actor feature-point array: a valid marker with a slot below the feature-point
//!    count writes its position; everything else is NaN (occluded / not seen this frame).
//! 2. Stabilise: the head pose is fitted on the visible stable points; every point is brought back
//!    to the neutral head frame.
//! 3. **Gaps** ([`crate::retarget::gaps`], [`SolverOptions::gaps`]): a feature point that is NaN
//!    after stabilisation is estimated from its last value and its visible neighbours'
//!    displacements since (or held, `gaps = "hold"`), with a confidence that decays with the
//!    occlusion's length; past `lost_after_s` it is lost (confidence 0) and eases back to its
//!    neutral S0 position, as does a point never seen. Each estimated point is counted
//!    ([`SolverCounters::held_points`]), each lost one too ([`SolverCounters::lost_points`]).
//!    Working in the *stabilised* frame means the rigid part of an occluded marker's motion
//!    comes from the head pose fitted on the stable set, so it moves with the head rather than
//!    freezing in space. Confidences go to [`SolvedFrame::confidence`] (1 for a measured point).
//!    Until a head pose has been fitted once, frames fail with [`SolveError::NoHeadPose`]
//!    (counted as failed by the pipeline): without a pose, mocap coordinates cannot be related to
//!    the neutral face at all.
//!
//!    **Smoothing** (off by default, [`SolverOptions::smoothing`]): a One Euro filter
//!    ([`crate::retarget::smooth`]) on the stabilised points, after gap filling.
//!
//! The time step of gaps and smoothing is the source timestamp's difference, or the receive
//! times' where the source has none (or it went backwards: a restarted server), clamped to
//! 0 … 0.1 s so a stall does not age every gap at once.
//! 4. RBF map into avatar feature points `F(s)`, displacements `d = F(s) − T0`, stamped
//!    `solved_ns`.
//! 5. LBS of the displacements over the mask: `v = v0 + Σ w d` into [`SolvedFrame::vertices`]
//!    (mask order, [`BridgeSolver::mask`]).
//!
//! The head pose reported in [`SolvedFrame::head`] is the actor's (neutral → current, mocap
//! space); `valid` is false on frames where it was held.

use std::fmt;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use glam::Vec3;

pub use crate::deform::Followers;
use crate::deform::{
    cluster, follow, ClusterError, ClusterInput, ClusterOptions, ClusterWeights, JawError,
    JawHinge, Lbs, LbsError, LidStop, MaskOffsets,
};
use crate::pipeline::{clock, HeadPose, MarkerFrame, SolvedFrame, SolvedLayout, Solver};
use crate::retarget::{
    GapFiller, GapOptions, LengthMismatch, OneEuro, OneEuroError, OneEuroOptions, PoseStatus, Rbf,
    RbfError, RbfOptions, StabilizeError, Stabilizer,
};
use crate::rig::{ActorRig, Rig};

/// Options of the geometry, beside the two rigs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SolverOptions {
    /// RBF form (affine term, regularisation).
    pub rbf: RbfOptions,
    /// Clustering of the avatar's mask (variant, k, falloff).
    pub cluster: ClusterOptions,
    /// Gap policy for occluded markers (fill or hold, loss limit).
    pub gaps: GapOptions,
    /// One Euro filter on the stabilised feature points (`None`: off, the default).
    pub smoothing: Option<OneEuroOptions>,
    /// Parts outside the mask that follow it (jaw, upper lashes, lid shells and lashes, sockets).
    pub followers: Followers,
}

/// Why the solver could not be set up. Set-up only, so it may own strings.
#[derive(Debug, Clone, PartialEq)]
pub enum SetupError {
    /// The two rigs do not have the same feature-point names.
    FeaturePointNames {
        actor: PathBuf,
        avatar: PathBuf,
        /// Actor feature points the avatar lacks.
        missing_on_avatar: Vec<String>,
        /// Avatar feature points the actor lacks.
        missing_on_actor: Vec<String>,
    },
    /// The actor rig's stable points cannot stabilise the head.
    Stabilize {
        actor: PathBuf,
        error: StabilizeError,
    },
    /// The RBF could not be fitted on the two neutral poses.
    Rbf {
        actor: PathBuf,
        avatar: PathBuf,
        error: RbfError,
    },
    /// The avatar's mask could not be clustered.
    Cluster {
        avatar: PathBuf,
        error: ClusterError,
    },
    /// The deformer could not be built.
    Lbs { avatar: PathBuf, error: LbsError },
    /// The avatar's jaw could not be set up.
    Jaw { avatar: PathBuf, error: JawError },
    /// The smoothing parameters are out of range.
    Smoothing(OneEuroError),
}

impl fmt::Display for SetupError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SetupError::FeaturePointNames {
                actor,
                avatar,
                missing_on_avatar,
                missing_on_actor,
            } => {
                write!(
                    f,
                    "actor rig {} and avatar rig {} must have the same feature-point names",
                    actor.display(),
                    avatar.display()
                )?;
                if !missing_on_avatar.is_empty() {
                    write!(
                        f,
                        "; missing on the avatar: {}",
                        missing_on_avatar.join(", ")
                    )?;
                }
                if !missing_on_actor.is_empty() {
                    write!(f, "; missing on the actor: {}", missing_on_actor.join(", "))?;
                }
                Ok(())
            }
            SetupError::Stabilize { actor, error } => {
                write!(
                    f,
                    "actor rig {}: stable feature points: {error}",
                    actor.display()
                )
            }
            SetupError::Rbf {
                actor,
                avatar,
                error,
            } => write!(
                f,
                "retargeting {} onto {}: {error}",
                actor.display(),
                avatar.display()
            ),
            SetupError::Cluster { avatar, error } => {
                write!(
                    f,
                    "avatar rig {}: clustering the mask: {error}",
                    avatar.display()
                )
            }
            SetupError::Lbs { avatar, error } => {
                write!(f, "avatar rig {}: {error}", avatar.display())
            }
            SetupError::Jaw { avatar, error } => {
                write!(f, "avatar rig {}: [jaw]: {error}", avatar.display())
            }
            SetupError::Smoothing(e) => write!(f, "smoothing: {e}"),
        }
    }
}

impl std::error::Error for SetupError {}

/// Why one frame could not be solved. `Copy`: it leaves the solver thread without allocating.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolveError {
    /// No head pose has been fitted yet (fewer than three stable markers seen so far).
    NoHeadPose {
        /// Stable feature points visible in this frame.
        visible_stable: usize,
    },
    /// A buffer had the wrong length (a wiring bug, reported rather than panicking).
    Length(LengthMismatch),
}

impl fmt::Display for SolveError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SolveError::NoHeadPose { visible_stable } => write!(
                f,
                "no head pose yet: {visible_stable} stable markers visible, at least 3 needed once"
            ),
            SolveError::Length(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for SolveError {}

impl From<LengthMismatch> for SolveError {
    fn from(e: LengthMismatch) -> Self {
        SolveError::Length(e)
    }
}

/// The avatar's deformation exactly as the bridge sets it up: the clustering weights (feature
/// point indices into the order given to [`avatar_deformer`]) and the [`Lbs`] built on them,
/// whose quantised weights are the ones the bridge blends with. `facebridge export` writes these
/// weights into a skinned glTF, so an engine skinning it reproduces the bridge's mesh.
#[derive(Debug, Clone)]
pub struct AvatarDeformer {
    /// The weights of every vertex that moves: the mask and the `followers`
    /// ([`ClusterWeights::mask`] lists them).
    pub weights: ClusterWeights,
    pub lbs: Lbs,
    /// The jaw's hinge, when the avatar has `[jaw]` parts and they follow: its three cage points
    /// come after the feature points in the displacements the LBS takes
    /// ([`JawHinge::drive_into`] writes them).
    pub jaw: Option<JawHinge>,
    /// Where each eye's lids meet under this deformation ([`Followers::lid_stop`]; empty when
    /// off): applied to the feature points' displacements before the hinges and the LBS.
    pub lids: LidStop,
}

/// Clusters the avatar's mask around its feature points `order` (avatar feature-point indices;
/// the deformer's feature point `j` is the avatar's `order[j]`), extends the weights to the
/// `followers` (sockets, the jaw, the upper lashes' turns, lid pieces) and builds the LBS
/// deformer. Set-up only (tens of milliseconds: one search per feature point).
pub fn avatar_deformer(
    avatar: &Rig,
    order: &[usize],
    cluster_options: ClusterOptions,
    followers: Followers,
) -> Result<AvatarDeformer, SetupError> {
    let fp_vertices: Vec<u32> = order
        .iter()
        .map(|&i| avatar.feature_points[i].vertex)
        .collect();
    let fp_tags: Vec<_> = order.iter().map(|&i| avatar.fp_tags[i]).collect();
    let stable: Vec<usize> = (0..order.len())
        .filter(|&j| avatar.feature_points[order[j]].stable)
        .collect();
    let weights = cluster(
        ClusterInput {
            mesh: &avatar.mesh,
            fp_vertices: &fp_vertices,
            mask: &avatar.mask,
            vertex_tags: &avatar.vertex_tags,
            fp_tags: &fp_tags,
            stable: &stable,
        },
        cluster_options,
    )
    .map_err(|error| SetupError::Cluster {
        avatar: avatar.file.clone(),
        error,
    })?;
    let (weights, jaw) =
        follow(avatar, &weights, order, followers).map_err(|error| SetupError::Jaw {
            avatar: avatar.file.clone(),
            error,
        })?;
    let lbs = Lbs::new(&avatar.mesh.positions, &weights).map_err(|error| SetupError::Lbs {
        avatar: avatar.file.clone(),
        error,
    })?;
    let lids = if followers.lid_stop {
        let rest: Vec<Vec3> = order
            .iter()
            .map(|&i| avatar.feature_points[i].position)
            .collect();
        LidStop::new(&avatar.mesh, &weights, &lbs, jaw.as_ref(), &fp_tags, &rest)
    } else {
        LidStop::none()
    };
    Ok(AvatarDeformer {
        weights,
        lbs,
        jaw,
        lids,
    })
}

/// Counters the solver thread bumps (atomics: readable from the control side without a lock).
#[derive(Debug, Default)]
pub struct SolverCounters {
    /// Frames solved successfully.
    pub frames: AtomicU64,
    /// Feature points filled by the gap policy (estimated, held or neutral), summed over frames.
    pub held_points: AtomicU64,
    /// Of those, points lost (occluded past the limit, or never seen), summed over frames.
    pub lost_points: AtomicU64,
    /// Frames in which at least one feature point was held.
    pub frames_with_gaps: AtomicU64,
    /// Frames whose head pose was held (too few stable markers visible).
    pub pose_held: AtomicU64,
    /// Frames in which an eye's lids were stopped at the avatar's closed eye ([`LidStop`]).
    pub lid_stops: AtomicU64,
}

/// The bridge solver. See the module documentation.
pub struct BridgeSolver {
    stabilizer: Stabilizer,
    rbf: Rbf,
    /// S0, actor order.
    actor_neutral: Vec<Vec3>,
    /// T0, actor order.
    avatar_neutral: Vec<Vec3>,
    /// Shared with `mesh` destinations that deform the frames themselves
    /// ([`BridgeSolver::deformer`]).
    lbs: Arc<Lbs>,
    /// The jaw's hinge (writes the cage displacements after the feature points').
    jaw: Option<JawHinge>,
    /// The lids' stops at the closed eye (empty when [`Followers::lid_stop`] is off).
    lids: LidStop,
    names: Vec<String>,
    /// Per-frame scratch, allocated once.
    raw: Vec<Vec3>,
    stabilized: Vec<Vec3>,
    gaps: GapFiller,
    smooth: Option<OneEuro>,
    displacements: Vec<Vec3>,
    /// Source timestamp and receive time of the previous frame (the time step).
    last_time: Option<(f64, u64)>,
    pose_seen: bool,
    counters: Arc<SolverCounters>,
    /// The actor in use.
    actor: ActorRig,
    /// For [`BridgeSolver::fitter`].
    rbf_options: RbfOptions,
    avatar_file: PathBuf,
    /// Run the LBS ([`BridgeSolver::set_deform`]); off, `out.vertices` is left untouched.
    deform: bool,
    /// Blend the `mesh16` offsets into `out.offsets` ([`BridgeSolver::set_offsets`]).
    offsets: Option<Arc<MaskOffsets>>,
}

/// What the actor contributes to a [`BridgeSolver`]: the head stabiliser and the RBF fitted on
/// the actor's neutral S0 (in the solver's feature-point order). Built off the solver thread by
/// [`ActorFitter::fit`] and swapped in between frames by [`BridgeSolver::install`], which
/// neither allocates nor frees (the replaced fit comes back in the same value, to be dropped
/// elsewhere).
#[derive(Debug, Clone)]
pub struct ActorFit {
    stabilizer: Stabilizer,
    rbf: Rbf,
    actor_neutral: Vec<Vec3>,
    /// The gap filler's neighbours and mirror partners, found on this actor's neutral.
    gaps: GapFiller,
    actor: ActorRig,
}

impl ActorFit {
    /// The actor this fit is for.
    pub fn actor(&self) -> &ActorRig {
        &self.actor
    }

    /// The actor's neutral S0, in the solver's feature-point order.
    pub fn actor_neutral(&self) -> &[Vec3] {
        &self.actor_neutral
    }
}

/// Everything needed to fit an [`ActorFit`] for one solver, on any thread
/// ([`BridgeSolver::fitter`]): the solver's feature-point order, the avatar's T0 in it and the
/// RBF form.
#[derive(Debug, Clone)]
pub struct ActorFitter {
    names: Vec<String>,
    avatar_neutral: Vec<Vec3>,
    rbf: RbfOptions,
    gaps: GapOptions,
    avatar: PathBuf,
}

impl ActorFitter {
    /// The solver's feature-point names, in its order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Fits the stabiliser and the RBF S0 → T0 for `actor`, whose feature points are matched to
    /// the solver's by name (any order; the same set of names, else
    /// [`SetupError::FeaturePointNames`]). Set-up work: allocates.
    pub fn fit(&self, actor: &ActorRig) -> Result<ActorFit, SetupError> {
        let mut order = Vec::with_capacity(self.names.len());
        let mut missing_on_actor = Vec::new();
        for name in &self.names {
            match actor.fp_index(name) {
                Some(i) => order.push(i),
                None => missing_on_actor.push(name.clone()),
            }
        }
        let missing_on_avatar: Vec<String> = actor
            .feature_points
            .iter()
            .filter(|f| !self.names.contains(&f.name))
            .map(|f| f.name.clone())
            .collect();
        if !missing_on_actor.is_empty() || !missing_on_avatar.is_empty() {
            return Err(SetupError::FeaturePointNames {
                actor: actor.file.clone(),
                avatar: self.avatar.clone(),
                missing_on_avatar,
                missing_on_actor,
            });
        }
        let actor_neutral: Vec<Vec3> = order
            .iter()
            .map(|&i| actor.feature_points[i].position)
            .collect();
        let stable: Vec<usize> = (0..order.len())
            .filter(|&k| actor.feature_points[order[k]].stable)
            .collect();
        let stabilizer =
            Stabilizer::new(&actor_neutral, &stable).map_err(|error| SetupError::Stabilize {
                actor: actor.file.clone(),
                error,
            })?;
        let rbf = Rbf::fit(&actor_neutral, &self.avatar_neutral, self.rbf).map_err(|error| {
            SetupError::Rbf {
                actor: actor.file.clone(),
                avatar: self.avatar.clone(),
                error,
            }
        })?;
        let tags: Vec<_> = order.iter().map(|&i| actor.fp_tags[i]).collect();
        Ok(ActorFit {
            stabilizer,
            rbf,
            gaps: GapFiller::new(&actor_neutral, &tags, self.gaps),
            actor_neutral,
            actor: actor.clone(),
        })
    }
}

impl fmt::Debug for BridgeSolver {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("BridgeSolver")
            .field("feature_points", &self.names.len())
            .field("mask_vertices", &self.lbs.mask().len())
            .finish_non_exhaustive()
    }
}

impl BridgeSolver {
    /// Sets up everything (see module docs) with a mesh rig as the actor. Clustering runs one
    /// Dijkstra per feature point over the avatar's mask: this is the slow part (tens of
    /// milliseconds).
    pub fn new(actor: &Rig, avatar: &Rig, opts: SolverOptions) -> Result<BridgeSolver, SetupError> {
        BridgeSolver::with_actor(&ActorRig::from_rig(actor), avatar, opts)
    }

    /// [`BridgeSolver::new`] with any actor: a mesh rig's or a calibrated one without a mesh
    /// ([`ActorRig`], `facebridge calibrate`).
    pub fn with_actor(
        actor: &ActorRig,
        avatar: &Rig,
        opts: SolverOptions,
    ) -> Result<BridgeSolver, SetupError> {
        BridgeSolver::build(actor, avatar, opts, true)
    }

    /// [`BridgeSolver::with_actor`] without the avatar's deformer: no clustering (four fifths
    /// of a replay's set-up CPU on ICT) unless [`Followers::lid_stop`] (on by default) needs
    /// it (the deformer is built for its [`LidStop`] and dropped), an empty
    /// [`BridgeSolver::mask`] (so
    /// [`Solver::layout`] has no vertices), no jaw, empty [`BridgeSolver::moving_offsets`], and
    /// deforming stays off ([`BridgeSolver::set_deform`] cannot turn it on: there is nothing to
    /// deform). The solved feature points, confidences and head pose are those of
    /// [`BridgeSolver::with_actor`], bit for bit. For bridges whose outputs are only `points` /
    /// `fp` OSC and JSON lines.
    pub fn points_only(
        actor: &ActorRig,
        avatar: &Rig,
        opts: SolverOptions,
    ) -> Result<BridgeSolver, SetupError> {
        BridgeSolver::build(actor, avatar, opts, false)
    }

    fn build(
        actor: &ActorRig,
        avatar: &Rig,
        opts: SolverOptions,
        deformer: bool,
    ) -> Result<BridgeSolver, SetupError> {
        // Map by name: avatar index of every actor feature point.
        let mut missing_on_avatar = Vec::new();
        let mut to_avatar = Vec::with_capacity(actor.fp_count());
        for fp in &actor.feature_points {
            match avatar.fp_index(&fp.name) {
                Some(i) => to_avatar.push(i),
                None => missing_on_avatar.push(fp.name.clone()),
            }
        }
        let missing_on_actor: Vec<String> = avatar
            .feature_points
            .iter()
            .filter(|f| actor.fp_index(&f.name).is_none())
            .map(|f| f.name.clone())
            .collect();
        if !missing_on_avatar.is_empty() || !missing_on_actor.is_empty() {
            return Err(SetupError::FeaturePointNames {
                actor: actor.file.clone(),
                avatar: avatar.file.clone(),
                missing_on_avatar,
                missing_on_actor,
            });
        }
        let avatar_neutral: Vec<Vec3> = to_avatar
            .iter()
            .map(|&i| avatar.feature_points[i].position)
            .collect();
        let names: Vec<String> = actor
            .feature_points
            .iter()
            .map(|f| f.name.clone())
            .collect();
        let fitter = ActorFitter {
            names: names.clone(),
            avatar_neutral: avatar_neutral.clone(),
            rbf: opts.rbf,
            gaps: opts.gaps,
            avatar: avatar.file.clone(),
        };
        let ActorFit {
            stabilizer,
            rbf,
            actor_neutral,
            gaps,
            actor,
        } = fitter.fit(actor)?;
        let (lbs, jaw, lids) = if deformer {
            let d = avatar_deformer(avatar, &to_avatar, opts.cluster, opts.followers)?;
            (d.lbs, d.jaw, d.lids)
        } else {
            // The neutral mesh and no mask vertex: nothing moves, nothing is clustered.
            let lbs = Lbs::rest(&avatar.mesh.positions, to_avatar.len()).map_err(|error| {
                SetupError::Lbs {
                    avatar: avatar.file.clone(),
                    error,
                }
            })?;
            // The lids' stop is the deformer's (the same bits as a mesh-mode solver's points):
            // a renderer skinning these points (`facebridge export`'s glTF) folds at a blink
            // without it. Built from the whole deformer, then all but the stop dropped.
            let lids = if opts.followers.lid_stop {
                avatar_deformer(avatar, &to_avatar, opts.cluster, opts.followers)?.lids
            } else {
                LidStop::none()
            };
            (lbs, None, lids)
        };
        let n = actor_neutral.len();
        let smooth = match opts.smoothing {
            None => None,
            Some(o) => Some(OneEuro::new(n, o).map_err(SetupError::Smoothing)?),
        };
        Ok(BridgeSolver {
            stabilizer,
            rbf,
            gaps,
            smooth,
            last_time: None,
            actor_neutral,
            avatar_neutral,
            displacements: vec![Vec3::ZERO; lbs.fp_count()],
            lbs: Arc::new(lbs),
            jaw,
            lids,
            names,
            actor,
            rbf_options: opts.rbf,
            avatar_file: avatar.file.clone(),
            deform: deformer,
            offsets: None,
            raw: vec![Vec3::NAN; n],
            stabilized: vec![Vec3::ZERO; n],
            pose_seen: false,
            counters: Arc::new(SolverCounters::default()),
        })
    }

    /// Feature-point names in the order of [`SolvedFrame::points`] (the actor rig's order).
    pub fn fp_names(&self) -> &[String] {
        &self.names
    }

    /// Avatar mesh vertex ids of [`SolvedFrame::vertices`], in order.
    pub fn mask(&self) -> &[u32] {
        self.lbs.mask()
    }

    /// Neutral positions of every avatar vertex (metres, Y-up).
    pub fn avatar_neutral_mesh(&self) -> &[Vec3] {
        self.lbs.neutral()
    }

    /// The actor's neutral feature points S0 (actor order).
    pub fn actor_neutral(&self) -> &[Vec3] {
        &self.actor_neutral
    }

    /// The avatar's neutral feature points T0 (actor order).
    pub fn avatar_neutral(&self) -> &[Vec3] {
        &self.avatar_neutral
    }

    /// The LBS offsets of the mask vertices that move (at least one non-zero weight), for
    /// `mesh16` destinations that compute them from the solved feature points
    /// ([`crate::io::osc::AvatarLayout::offsets`]). Set-up only (copies their weights). With a
    /// jaw, they take the displacements [`BridgeSolver::jaw`] completes.
    pub fn moving_offsets(&self) -> crate::deform::MaskOffsets {
        self.lbs.offsets(&self.lbs.moving())
    }

    /// The avatar's deformer (over [`BridgeSolver::mask`], taking the displacements
    /// [`BridgeSolver::jaw`] completes), for `mesh` destinations that deform each frame into
    /// their datagrams themselves ([`crate::io::osc::OscSinkConfig::deform`]; the bridge then
    /// turns [`BridgeSolver::set_deform`] off).
    pub fn deformer(&self) -> Arc<Lbs> {
        self.lbs.clone()
    }

    /// The jaw's hinge, when the avatar's jaw parts follow ([`Followers::jaw`]).
    pub fn jaw(&self) -> Option<JawHinge> {
        self.jaw.clone()
    }

    /// Whether each solve deforms the avatar mask (LBS into `out.vertices`; on by default).
    /// Off, the solve stops at the feature points and the head pose and leaves `out.vertices`
    /// as they were: for a bridge whose outputs never read the vertices (points-mode OSC,
    /// where the renderer skins; [`crate::bridge::BridgeConfig::needs_vertices`]). Set-up,
    /// not per frame.
    pub fn set_deform(&mut self, on: bool) {
        self.deform = on && !self.lbs.mask().is_empty();
    }

    /// See [`BridgeSolver::set_deform`].
    pub fn deforms(&self) -> bool {
        self.deform
    }

    /// Blend `offsets` (the avatar's [`BridgeSolver::moving_offsets`], as the bridge's `mesh16`
    /// destinations have them) into [`SolvedFrame::offsets`] on every solve, so those sinks
    /// only quantise and send. The bridge turns it on when the sinks run on an emitter thread
    /// of their own (lossless replays, the bench's throughput phase): there the blend on the
    /// sink's thread left the solver idle while the emitter did most of the work. With the
    /// sinks on the solver thread (the live default) the sink blends, fused with its
    /// quantisation, as before. Set-up, not per frame; `None` turns it off.
    /// `offsets` must blend this solver's feature-point displacements (one per feature point);
    /// returns whether it was taken (else nothing changes).
    pub fn set_offsets(&mut self, offsets: Option<Arc<MaskOffsets>>) -> bool {
        if offsets
            .as_ref()
            .is_some_and(|o| o.fp_count() != self.displacements.len())
        {
            return false;
        }
        self.offsets = offsets;
        true
    }

    /// Shared counters (gap filling, held poses).
    pub fn counters(&self) -> Arc<SolverCounters> {
        self.counters.clone()
    }

    /// The actor in use (the one set up with, or the last one installed).
    pub fn actor(&self) -> &ActorRig {
        &self.actor
    }

    /// A fitter for new actors of this solver (same feature points, avatar and RBF form), to
    /// be used on another thread (re-calibration).
    pub fn fitter(&self) -> ActorFitter {
        ActorFitter {
            names: self.names.clone(),
            avatar_neutral: self.avatar_neutral.clone(),
            rbf: self.rbf_options,
            gaps: self.gaps.options(),
            avatar: self.avatar_file.clone(),
        }
    }

    /// Swaps in a new actor fit between frames: the head pose and held points start again from
    /// the new neutral, and gap filling uses the neighbours found on it. `fit` must come from this solver's [`BridgeSolver::fitter`] (else it is
    /// left alone and `false` returned). No allocation and no deallocation: `fit` holds the old
    /// fit afterwards — drop it off the real-time thread.
    pub fn install(&mut self, fit: &mut ActorFit) -> bool {
        if fit.actor_neutral.len() != self.actor_neutral.len() {
            return false;
        }
        std::mem::swap(&mut self.stabilizer, &mut fit.stabilizer);
        std::mem::swap(&mut self.rbf, &mut fit.rbf);
        std::mem::swap(&mut self.actor_neutral, &mut fit.actor_neutral);
        std::mem::swap(&mut self.gaps, &mut fit.gaps);
        std::mem::swap(&mut self.actor, &mut fit.actor);
        self.reset();
        true
    }

    /// Forgets gap state, the filter state and the head pose (e.g. after the marker set changed).
    pub fn reset(&mut self) {
        self.gaps.reset();
        if let Some(f) = &mut self.smooth {
            f.reset();
        }
        self.last_time = None;
        self.pose_seen = false;
    }

    /// Seconds since the previous frame (see module docs), and remembers this frame's times.
    fn time_step(&mut self, input: &MarkerFrame) -> f32 {
        let ts = input.source_time.timestamp_s;
        let dt = match self.last_time {
            None => 0.0,
            Some((last_ts, last_recv)) => {
                let d = ts - last_ts;
                if d.is_finite() && d > 0.0 {
                    d
                } else {
                    input.recv_ns.saturating_sub(last_recv) as f64 * 1e-9
                }
            }
        };
        self.last_time = Some((ts, input.recv_ns));
        dt.clamp(0.0, 0.1) as f32
    }
}

/// `f32`s of [`SolvedFrame::offsets`] for `o`: 12 per block of four vertices.
fn offsets_len(o: &MaskOffsets) -> usize {
    12 * o.len().div_ceil(4)
}

impl Solver for BridgeSolver {
    type Error = SolveError;

    fn layout(&self) -> SolvedLayout {
        SolvedLayout {
            points: self.names.len(),
            vertices: self.lbs.mask().len(),
        }
    }

    fn offsets_len(&self) -> usize {
        self.offsets.as_deref().map_or(0, offsets_len)
    }

    fn solve_into(&mut self, input: &MarkerFrame, out: &mut SolvedFrame) -> Result<(), SolveError> {
        let n = self.raw.len();
        self.raw.fill(Vec3::NAN);
        for m in input.markers() {
            let slot = usize::from(m.slot);
            if m.valid && slot < n {
                let p = Vec3::from_array(m.position);
                if p.is_finite() {
                    self.raw[slot] = p;
                }
            }
        }
        let status = self
            .stabilizer
            .stabilize_into(&self.raw, &mut self.stabilized)?;
        match status {
            PoseStatus::Fitted { .. } => self.pose_seen = true,
            PoseStatus::Held { finite } => {
                if !self.pose_seen {
                    return Err(SolveError::NoHeadPose {
                        visible_stable: finite,
                    });
                }
                self.counters.pose_held.fetch_add(1, Ordering::Relaxed);
            }
        }
        let dt = self.time_step(input);
        let filled = self
            .gaps
            .fill_into(&mut self.stabilized, dt, &mut out.confidence)?;
        if filled.filled > 0 {
            let c = &self.counters;
            c.held_points
                .fetch_add(u64::from(filled.filled), Ordering::Relaxed);
            c.lost_points
                .fetch_add(u64::from(filled.lost), Ordering::Relaxed);
            c.frames_with_gaps.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(f) = &mut self.smooth {
            f.filter_into(&mut self.stabilized, dt)?;
        }
        self.rbf.map_into(&self.stabilized, &mut out.points)?;
        LengthMismatch::check("solved feature points", n, out.points.len())?;
        // The points carry the shrunk displacement, and the displacement is recomputed from
        // them, so a sink blending `points − T0` itself gets the same bits.
        self.rbf.shrink_points_into(
            &mut out.points,
            &self.avatar_neutral,
            &mut self.displacements,
        );
        // The lids stop at the avatar's closed eye (points and displacements, as above).
        let stopped = self.lids.apply_points(
            &mut out.points,
            &self.avatar_neutral,
            &mut self.displacements,
        );
        if stopped > 0 {
            self.counters.lid_stops.fetch_add(1, Ordering::Relaxed);
        }
        let pose = self.stabilizer.pose();
        out.head = HeadPose {
            valid: matches!(status, PoseStatus::Fitted { .. }),
            rotation: pose.rotation,
            translation: pose.translation,
        };
        out.solved_ns = clock::now_ns();
        if let Some(j) = self
            .jaw
            .as_ref()
            .filter(|_| self.deform || self.offsets.is_some())
        {
            j.drive_into(&mut self.displacements)?;
        }
        if self.deform {
            self.lbs
                .deform_mask_into(&self.displacements, &mut out.vertices)?;
        }
        if let Some(o) = &self.offsets {
            LengthMismatch::check("mesh16 offsets", offsets_len(o), out.offsets.len())?;
            let dst = &mut out.offsets;
            o.for_each_block(&self.displacements, |b, xyz| {
                // The length was checked above: every block has its 12 places.
                if let Some(d) = dst.get_mut(12 * b..12 * b + 12) {
                    d.copy_from_slice(xyz);
                }
            })?;
        }
        self.counters.frames.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ict() -> Rig {
        Rig::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/rigs/ict.toml"))
            .unwrap()
    }

    /// A re-calibrated solver fills gaps from the neighbours of the *new* neutral, as a solver
    /// set up with that actor does (not from the neighbours found on the old one).
    #[test]
    fn install_rebuilds_the_gap_fillers_neighbours_on_the_new_neutral() {
        let rig = ict();
        let opts = SolverOptions::default();
        let mut solver = BridgeSolver::new(&rig, &rig, opts).unwrap();
        // Another face: half as wide, a little deeper.
        let mut other = ActorRig::from_rig(&rig);
        for p in &mut other.feature_points {
            p.position *= Vec3::new(0.5, 1.0, 1.2);
        }
        let fresh = BridgeSolver::with_actor(&other, &rig, opts).unwrap();
        let n = solver.fp_names().len();
        let changed = (0..n).any(|j| solver.gaps.neighbours(j) != fresh.gaps.neighbours(j));
        assert!(changed, "the test's warp must change some neighbour set");
        let mut fit = solver.fitter().fit(&other).unwrap();
        assert!(solver.install(&mut fit));
        for j in 0..n {
            assert_eq!(
                solver.gaps.neighbours(j),
                fresh.gaps.neighbours(j),
                "{}",
                solver.fp_names()[j]
            );
            assert_eq!(solver.gaps.mirror_partner(j), fresh.gaps.mirror_partner(j));
        }
        assert_eq!(solver.gaps.options(), fresh.gaps.options());
    }
}
