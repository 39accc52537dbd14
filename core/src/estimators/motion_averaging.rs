//! Global motion averaging: merges overlapping local star reconstructions into global models
//! (paper §3.3; reference-notes.md §10–§11; used by `gluemap merge-stars`).
//!
//! 1. **Edges**: every star `l` with centre `i` gives one edge `i → j` per member `j` with
//!    overlap `o > 0`: the relative pose `cam_j_from_cam_i`, the member's centre in the centre's
//!    frame (star units), `o`, and the median triangulation angle when known. Only
//!    centre–member edges are used (as the reference).
//! 2. Optional **two-way check** (reference §9 step 2, off by default): when a pair is seen
//!    from both of its stars and the two relative poses disagree by more than the rotation or
//!    translation-direction threshold, both edges are dropped. Off by default because one
//!    outlier star then also removes the good reverse edges of all its members, while robust
//!    rotation averaging keeps them.
//! 3. **Rotation averaging** ([`super::rotation_averaging`]), one result per connected
//!    component, outlier edges removed by the angular threshold.
//! 4. **Baselines** for similarity averaging, from the rotation inliers:
//!    * *triangulation-angle rule*: an edge whose median triangulation angle θ is known and
//!      below `min_triangulation_angle_deg` (1°, the reference's gate) is skipped; above it the
//!      weight is `o · min(1, θ / full_weight_triangulation_angle_deg)` (5°), so near-degenerate
//!      baselines count less; unknown θ keeps `o`;
//!    * *frame* ([`BaselineFrame`]): the member's centre `p_j` in the centre frame is rotated to
//!      the world by the star's rotation `W_l` — the chordal mean of `R_kᵀ R^l_k` over the
//!      star's inlier views (default; averages out per-view rotation noise) — or, as the
//!      reference, by `R_jᵀ R^l_j` of the member alone (`b = −R_jᵀ t^l_j`).
//! 5. **Similarity averaging** ([`super::similarity_averaging`]), split again into components.
//!    Stars without inlier baselines in a component (e.g. all gated) get their scale
//!    afterwards as the median of `‖b‖ / ‖c_j − c_i‖` over their edges inside it.
//! 6. **Intrinsics averaging** ([`super::intrinsics_averaging`]) per camera id of the star set;
//!    cameras listed in [`MergeOptions::known_cameras`] keep their parameters.
//! 7. One [`Reconstruction`] per component with ≥ `min_component_size` images (no 3D points);
//!    every image that ends in none is listed in [`MergeResult::dropped_images`] with the
//!    reason — nothing is dropped silently.

use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use super::intrinsics_averaging::{average_intrinsics, is_single_focal, IntrinsicsSample};
use super::rotation_averaging::{average_rotations, RelativeRotation, RotationAveragingOptions};
use super::similarity_averaging::{average_similarities, ScaledBaseline, SimilarityAveragingOptions};
use super::star::StarSet;
use super::EstimatorError;
use crate::scene::{CameraId, Image, ImageId, Reconstruction, Rigid3};

/// How a star's baselines are rotated into the world frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BaselineFrame {
    /// The chordal mean of `R_kᵀ R^l_k` over the star's inlier views.
    #[default]
    StarMean,
    /// The member's own global rotation: `b = −R_jᵀ t^l_j` (reference-notes.md §11.5).
    Member,
}

#[derive(Debug, Clone, PartialEq)]
pub struct MergeOptions {
    pub rotation: RotationAveragingOptions,
    pub similarity: SimilarityAveragingOptions,
    pub baseline_frame: BaselineFrame,
    /// `(rotation°, translation°)` thresholds of the two-way check; None (default) disables it.
    pub two_way_check_deg: Option<(f64, f64)>,
    /// Edges with a smaller known triangulation angle are skipped in similarity averaging (1°).
    pub min_triangulation_angle_deg: f64,
    /// Edges with a known triangulation angle below this are down-weighted linearly (5°).
    pub full_weight_triangulation_angle_deg: f64,
    /// Components with fewer images are not output (3).
    pub min_component_size: usize,
    /// Cameras whose parameters are known: not replaced by the average.
    pub known_cameras: BTreeSet<CameraId>,
    /// Mark known cameras refinable (they are still not replaced by the average).
    pub refine_known: bool,
}

impl Default for MergeOptions {
    fn default() -> Self {
        Self {
            rotation: RotationAveragingOptions::default(),
            similarity: SimilarityAveragingOptions::default(),
            baseline_frame: BaselineFrame::StarMean,
            two_way_check_deg: None,
            min_triangulation_angle_deg: 1.0,
            full_weight_triangulation_angle_deg: 5.0,
            min_component_size: 3,
            known_cameras: BTreeSet::new(),
            refine_known: false,
        }
    }
}

/// Why an image is in no output model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DropReason {
    /// No star edge with positive overlap touches it.
    NoEdges,
    /// Its rotation-averaging component (after the outlier filter) is too small.
    RotationComponent,
    /// Its similarity-averaging component (after gating and the outlier filter) is too small,
    /// or none of its edges reached similarity averaging.
    SimilarityComponent,
}

impl DropReason {
    pub fn describe(self) -> &'static str {
        match self {
            Self::NoEdges => "no star edge with positive overlap",
            Self::RotationComponent => "rotation-averaging component smaller than the minimum (after outlier removal)",
            Self::SimilarityComponent => {
                "similarity-averaging component smaller than the minimum (after gating / outlier removal)"
            }
        }
    }
}

/// One global model.
#[derive(Debug, Clone, PartialEq)]
pub struct MergedComponent {
    /// Cameras (averaged intrinsics), images with `cam_from_world`, no 3D points.
    pub reconstruction: Reconstruction,
    /// `s_l` per star index (star units = `s_l ×` global units; depth scale `1/s_l`), for
    /// the stars whose centre is in this component.
    pub star_scales: BTreeMap<usize, f64>,
    /// The star whose scale is 1 (global units are its units).
    pub gauge_star: usize,
}

impl MergedComponent {
    /// Depth scale `1/s_l` that makes star `l`'s depths globally consistent (`D̃ = D / s_l`).
    pub fn depth_scale(&self, star: usize) -> Option<f64> {
        self.star_scales.get(&star).map(|s| 1.0 / s)
    }
}

/// Counts and timings of one merge.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MergeStats {
    pub num_stars: usize,
    pub num_edges: usize,
    pub two_way_rejected: usize,
    pub rotation_outliers: usize,
    pub triangulation_gated: usize,
    pub similarity_outliers: usize,
    pub rotation_iterations: usize,
    pub similarity_iterations: usize,
    pub rotation_seconds: f64,
    pub similarity_seconds: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct MergeResult {
    /// Largest first.
    pub components: Vec<MergedComponent>,
    pub dropped_images: Vec<(ImageId, DropReason)>,
    pub stats: MergeStats,
}

#[derive(Debug, Clone, Copy)]
struct StarEdge {
    star: usize,
    i: usize,
    j: usize,
    rel: Rigid3,
    /// Member centre in the centre camera frame (star units).
    position: Vector3<f64>,
    o: f64,
    tri: Option<f64>,
}

/// Translation direction of the relative pose (unit, or zero).
fn unit(v: &Vector3<f64>) -> Vector3<f64> {
    let n = v.norm();
    if n > 0.0 {
        v / n
    } else {
        *v
    }
}

/// Projects a 3×3 matrix to the nearest rotation (Frobenius), via SVD.
fn project_to_rotation(m: &Matrix3<f64>) -> UnitQuaternion<f64> {
    let svd = m.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(vt)) => {
            let mut d = Matrix3::identity();
            if (u * vt).determinant() < 0.0 {
                d[(2, 2)] = -1.0;
            }
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(u * d * vt))
        }
        _ => UnitQuaternion::identity(),
    }
}

/// Merges a star set into global models (see the module docs).
pub fn merge_stars(set: &StarSet, options: &MergeOptions) -> Result<MergeResult, EstimatorError> {
    set.validate()?;
    let ids: Vec<ImageId> = set.images.keys().copied().collect();
    let index: BTreeMap<ImageId, usize> = ids.iter().enumerate().map(|(k, &id)| (id, k)).collect();
    let n = ids.len();
    let mut stats = MergeStats { num_stars: set.stars.len(), ..Default::default() };

    // 1. Edges.
    let mut edges: Vec<StarEdge> = Vec::new();
    for (l, star) in set.stars.iter().enumerate() {
        let i = index[&star.views[0].image_id];
        for k in 1..star.views.len() {
            let v = &star.views[k];
            if v.overlap <= 0.0 {
                continue;
            }
            let rel = star.member_from_center(k);
            edges.push(StarEdge {
                star: l,
                i,
                j: index[&v.image_id],
                rel,
                position: rel.center(),
                o: v.overlap,
                tri: star.triangulation_angle_deg(k),
            });
        }
    }
    stats.num_edges = edges.len();
    let mut touched = vec![false; n];
    for e in &edges {
        touched[e.i] = true;
        touched[e.j] = true;
    }

    // 2. Two-way check.
    let mut alive = vec![true; edges.len()];
    if let Some((rot_thr, trans_thr)) = options.two_way_check_deg {
        let mut by_pair: BTreeMap<(usize, usize), usize> = BTreeMap::new();
        for (k, e) in edges.iter().enumerate() {
            by_pair.entry((e.i, e.j)).or_insert(k);
        }
        for (k, e) in edges.iter().enumerate() {
            if e.i > e.j {
                continue;
            }
            let Some(&r) = by_pair.get(&(e.j, e.i)) else { continue };
            let (a, b) = (&e.rel, &edges[r].rel); // a = j_from_i, b = i_from_j
            let rot_err = (a.rotation * b.rotation).angle().to_degrees();
            let ta = unit(&a.translation);
            let tb = unit(&b.translation);
            let trans_err = (-ta.dot(&(a.rotation * tb))).clamp(-1.0, 1.0).acos().to_degrees();
            if rot_err > rot_thr || trans_err > trans_thr {
                alive[k] = false;
                alive[r] = false;
            }
        }
        stats.two_way_rejected = alive.iter().filter(|a| !**a).count();
    }

    // 3. Rotation averaging.
    let t0 = Instant::now();
    let rot_edges: Vec<RelativeRotation> = edges
        .iter()
        .zip(&alive)
        .map(|(e, &a)| RelativeRotation { i: e.i, j: e.j, rotation: e.rel.rotation, weight: if a { e.o } else { 0.0 } })
        .collect();
    let mut rot_opts = options.rotation;
    rot_opts.min_component_size = options.min_component_size;
    let ra = average_rotations(n, &rot_edges, &rot_opts)?;
    stats.rotation_seconds = t0.elapsed().as_secs_f64();
    stats.rotation_iterations = ra.iterations;
    stats.rotation_outliers = alive.iter().zip(&ra.inlier).filter(|(a, i)| **a && !**i).count();
    let lookup = ra.node_lookup(n);
    let rotation_of =
        |v: usize| -> Option<UnitQuaternion<f64>> { lookup[v].map(|(c, k)| ra.components[c].rotations[k]) };

    // 4. Baselines.
    let t1 = Instant::now();
    let mut star_rot: Vec<Option<UnitQuaternion<f64>>> = vec![None; set.stars.len()];
    if options.baseline_frame == BaselineFrame::StarMean {
        let mut acc: Vec<Matrix3<f64>> = vec![Matrix3::zeros(); set.stars.len()];
        let mut cnt = vec![0usize; set.stars.len()];
        for (k, e) in edges.iter().enumerate() {
            if !ra.inlier[k] {
                continue;
            }
            if let (Some(ri), Some(rj)) = (rotation_of(e.i), rotation_of(e.j)) {
                if cnt[e.star] == 0 {
                    acc[e.star] += ri.inverse().to_rotation_matrix().into_inner();
                    cnt[e.star] += 1;
                }
                acc[e.star] += (rj.inverse() * e.rel.rotation).to_rotation_matrix().into_inner();
                cnt[e.star] += 1;
            }
        }
        for l in 0..set.stars.len() {
            if cnt[l] > 0 {
                star_rot[l] = Some(project_to_rotation(&acc[l]));
            }
        }
    }
    let mut baselines = Vec::new();
    for (k, e) in edges.iter().enumerate() {
        if !ra.inlier[k] {
            continue;
        }
        let (Some(_), Some(rj)) = (rotation_of(e.i), rotation_of(e.j)) else { continue };
        let mut w = e.o;
        if let Some(theta) = e.tri {
            if theta < options.min_triangulation_angle_deg {
                stats.triangulation_gated += 1;
                continue;
            }
            if options.full_weight_triangulation_angle_deg > 0.0 {
                w *= (theta / options.full_weight_triangulation_angle_deg).min(1.0);
            }
        }
        let b = match (options.baseline_frame, star_rot[e.star]) {
            (BaselineFrame::StarMean, Some(wl)) => wl * e.position,
            _ => -(rj.inverse() * e.rel.translation),
        };
        baselines.push(ScaledBaseline { star: e.star, i: e.i, j: e.j, baseline: b, weight: w });
    }

    // 5. Similarity averaging.
    let mut sim_opts = options.similarity;
    sim_opts.min_component_size = options.min_component_size;
    let sa = average_similarities(n, set.stars.len(), &baselines, &sim_opts)?;
    stats.similarity_seconds = t1.elapsed().as_secs_f64();
    stats.similarity_iterations = sa.iterations;
    stats.similarity_outliers = sa.inlier.iter().filter(|x| !**x).count();

    // 6. Intrinsics per camera id.
    let cam_ids: Vec<CameraId> = set.cameras.keys().copied().collect();
    let cam_index: BTreeMap<CameraId, usize> = cam_ids.iter().enumerate().map(|(k, &c)| (c, k)).collect();
    let mut samples: Vec<(usize, IntrinsicsSample)> = Vec::new();
    for star in &set.stars {
        for v in &star.views {
            if let (Some(s), Some(im)) = (v.intrinsics, set.images.get(&v.image_id)) {
                samples.push((cam_index[&im.camera_id], s));
            }
        }
    }
    let single: Vec<bool> = cam_ids.iter().map(|c| is_single_focal(set.cameras[c].model)).collect();
    let mut known = BTreeMap::new();
    for c in &options.known_cameras {
        if let (Some(&b), Some(cam)) = (cam_index.get(c), set.cameras.get(c)) {
            let f = cam.model.focal_length_idxs();
            let (fx, fy) = if f.len() >= 2 {
                (cam.params[f[0]], cam.params[f[1]])
            } else {
                (cam.mean_focal_length(), cam.mean_focal_length())
            };
            known.insert(b, IntrinsicsSample { fx, fy, principal_point: Some(cam.principal_point()) });
        }
    }
    let averaged = average_intrinsics(&samples, cam_ids.len(), &single, &known, options.refine_known);
    let mut cameras = set.cameras.clone();
    for (b, a) in averaged.iter().enumerate() {
        if let (Some(a), Some(cam)) = (a, cameras.get_mut(&cam_ids[b])) {
            if !a.known {
                a.apply_to(cam);
            }
        }
    }

    // 7. Models.
    let mut stars_by_center: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (l, star) in set.stars.iter().enumerate() {
        stars_by_center[index[&star.views[0].image_id]].push(l);
    }
    let mut edges_by_star: Vec<Vec<usize>> = vec![Vec::new(); set.stars.len()];
    for (k, e) in edges.iter().enumerate() {
        edges_by_star[e.star].push(k);
    }
    let mut components = Vec::new();
    let mut placed = vec![false; n];
    for comp in &sa.components {
        let mut rec = Reconstruction::new();
        let mut centre_of: BTreeMap<usize, Vector3<f64>> = BTreeMap::new();
        for (&v, c) in comp.nodes.iter().zip(&comp.centers) {
            let Some(r) = rotation_of(v) else { continue };
            centre_of.insert(v, *c);
            placed[v] = true;
            let im = &set.images[&ids[v]];
            if let Some(cam) = cameras.get(&im.camera_id) {
                rec.cameras.entry(im.camera_id).or_insert_with(|| cam.clone());
            }
            let image = Image {
                image_id: im.image_id,
                name: im.name.clone(),
                camera_id: im.camera_id,
                frame_id: 0,
                points2d: Vec::new(),
            };
            rec.add_image_with_trivial_frame(image, Some(Rigid3::new(r, -(r * c))));
        }
        let mut star_scales: BTreeMap<usize, f64> =
            comp.stars.iter().copied().zip(comp.scales.iter().copied()).collect();
        // Stars without inlier baselines here: median ‖b‖ / ‖c_j − c_i‖ over their edges.
        let mut extra: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
        for v in &comp.nodes {
            for &l in &stars_by_center[*v] {
                if star_scales.contains_key(&l) {
                    continue;
                }
                for &k in &edges_by_star[l] {
                    let e = &edges[k];
                    if let (Some(ci), Some(cj)) = (centre_of.get(&e.i), centre_of.get(&e.j)) {
                        let d = (cj - ci).norm();
                        if d > 0.0 {
                            extra.entry(l).or_default().push(e.position.norm() / d);
                        }
                    }
                }
            }
        }
        for (l, mut v) in extra {
            v.sort_by(|a, b| a.total_cmp(b));
            if let Some(&m) = v.get((v.len().saturating_sub(1)) / 2) {
                if m.is_finite() && m > 0.0 {
                    star_scales.insert(l, m);
                }
            }
        }
        components.push(MergedComponent { reconstruction: rec, star_scales, gauge_star: comp.gauge_star });
    }
    let mut dropped = Vec::new();
    for v in 0..n {
        if placed[v] {
            continue;
        }
        let reason = if !touched[v] {
            DropReason::NoEdges
        } else if lookup[v].is_none() {
            DropReason::RotationComponent
        } else {
            DropReason::SimilarityComponent
        };
        dropped.push((ids[v], reason));
    }
    Ok(MergeResult { components, dropped_images: dropped, stats })
}
