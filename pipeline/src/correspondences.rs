//! Reads the front end's output from the COLMAP database into the in-memory
//! [`CorrespondenceGraph`] the mapping stages share: cameras, images with keypoint positions,
//! and every pair with a valid verified geometry (its inlier matches, its putative-match count
//! and its relative pose).
//!
//! A database written by COLMAP itself stores no relative pose for most pairs
//! (`compute_relative_pose` is off there); for those the pose is recovered here from the stored
//! `E` (CALIBRATED) or from `F` and the two cameras (`E = K₂ᵀ F K₁`), decomposed with the
//! cheirality test over the inliers — the same computation as our verification's.

use std::collections::BTreeMap;

use gluemap_core::geometry::config::TwoViewGeometryConfig;
use gluemap_core::geometry::relative_pose::{normalized_matches, pose_from_essential, relative_pose_from_fundamental};
use gluemap_core::pipeline::stages::ImagePair;
use gluemap_core::scene::{Camera, CorrespondenceGraph, GraphImage, PairGeometry, Rigid3};
use gluemap_interop::database::{image_ids_from_pair_id, Database};
use rayon::prelude::*;

use crate::error::{PipelineError, ResultExt};
use crate::matching::{images_with_features, keypoint_positions};

const STAGE: &str = "correspondences";

/// Loads the graph; pairs with fewer than `min_inliers` inliers or an invalid configuration
/// are left out.
pub fn load_correspondence_graph(db: &Database, min_inliers: usize) -> Result<CorrespondenceGraph, PipelineError> {
    let mut graph = CorrespondenceGraph::default();
    for cam in db.read_all_cameras().bad_input()? {
        graph.cameras.insert(cam.camera_id, cam);
    }
    for row in images_with_features(db)? {
        let keypoints =
            db.read_keypoints(row.image_id).bad_input()?.map(|k| keypoint_positions(&k)).unwrap_or_default();
        graph.images.insert(
            row.image_id,
            GraphImage { image_id: row.image_id, name: row.name, camera_id: row.camera_id, keypoints },
        );
    }
    let mut num_matches: BTreeMap<u64, usize> = BTreeMap::new();
    db.for_each_matches(|(pair_id, m)| {
        num_matches.insert(pair_id, m.0.len());
        Ok(())
    })
    .failed_in(STAGE)?;
    let mut pending: Vec<(ImagePair, PairGeometry, Option<gluemap_interop::database::TwoViewGeometry>)> = Vec::new();
    db.for_each_two_view_geometry(|(pair_id, g)| {
        let (Ok((a, b)), true) = (image_ids_from_pair_id(pair_id), g.config.is_valid()) else { return Ok(()) };
        if g.inlier_matches.0.len() < min_inliers || !graph.images.contains_key(&a) || !graph.images.contains_key(&b) {
            return Ok(());
        }
        let pair = ImagePair::new(a, b);
        // The database stores the pair with first < second (COLMAP's pair_id order), so the
        // row's image 1 is `pair.first`.
        let geometry = PairGeometry {
            config: g.config,
            num_matches: num_matches.get(&pair_id).copied().unwrap_or(g.inlier_matches.0.len()),
            inlier_matches: g.inlier_matches.0.clone(),
            cam2_from_cam1: g.cam2_from_cam1,
            score: 0.0,
            fundamental: g.f,
        };
        let need_pose = geometry.cam2_from_cam1.is_none();
        pending.push((pair, geometry, need_pose.then_some(g)));
        Ok(())
    })
    .failed_in(STAGE)?;
    let recovered: Vec<(ImagePair, PairGeometry)> = pending
        .into_par_iter()
        .map(|(pair, mut geometry, row)| {
            if let Some(row) = row {
                geometry.cam2_from_cam1 = recover_relative_pose(&graph, pair, &row);
            }
            (pair, geometry)
        })
        .collect();
    graph.pairs.extend(recovered);
    Ok(graph)
}

/// The relative pose of a stored geometry without one (see the module documentation).
fn recover_relative_pose(
    graph: &CorrespondenceGraph,
    pair: ImagePair,
    row: &gluemap_interop::database::TwoViewGeometry,
) -> Option<Rigid3> {
    let (im1, im2) = (graph.images.get(&pair.first)?, graph.images.get(&pair.second)?);
    let (c1, c2): (&Camera, &Camera) = (graph.cameras.get(&im1.camera_id)?, graph.cameras.get(&im2.camera_id)?);
    let matches = &row.inlier_matches.0;
    let pose = match (row.config, row.e, row.f) {
        (TwoViewGeometryConfig::Calibrated, Some(e), _) | (_, Some(e), None) => {
            let (x1, x2) = normalized_matches(c1, &im1.keypoints, c2, &im2.keypoints, matches);
            pose_from_essential(&e, &x1, &x2)
        }
        (_, _, Some(f)) => relative_pose_from_fundamental(&f, c1, &im1.keypoints, c2, &im2.keypoints, matches),
        _ => None,
    };
    pose.map(|p| p.cam2_from_cam1)
}
