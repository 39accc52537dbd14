//! Identical cameras of an imported database become one camera (`[view_graph]
//! merge_identical_cameras`, on by default).
//!
//! Why: COLMAP's feature extractor gives every image its own camera unless told otherwise
//! (`ImageReaderOptions`: no `single_camera`), and without EXIF every one of them starts from the
//! same guess `1.2 · max(width, height)`. Each focal length must then be found from that image's
//! views alone, which global SfM cannot do where view-graph calibration is degenerate (optical
//! axes that meet, as in turntable and object captures). Measured on dtu_robot_vase over 5
//! verification seeds (bench/frontend/results.md, run 9): AUC@3 11.8 with one camera per image,
//! 80.8 with the images on one camera. gluemap's own extraction already shares a camera between
//! images of one size (`[features] intrinsics_mode = "shared"`); this gives an imported database
//! the same footing without guessing more than the database says: only cameras that are equal in
//! everything the database stores (model, size, every parameter bit for bit, the prior flag) and
//! in whether the run holds them fixed are merged. Images with different EXIF focal lengths, sizes
//! or calibrations keep their cameras.
//!
//! The merged camera keeps the smallest id of its group; the output models use it. The output
//! database (a copy of the imported one) keeps its cameras as they were.

use std::collections::{BTreeMap, BTreeSet};

use gluemap_core::scene::{Camera, CameraId, CameraModelId, CorrespondenceGraph};

/// What [`merge_identical_cameras`] did: for every camera that absorbed others, the ids it absorbed.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MergedCameras {
    pub cameras_before: usize,
    pub merged: BTreeMap<CameraId, Vec<CameraId>>,
}

impl MergedCameras {
    pub fn cameras_after(&self) -> usize {
        self.cameras_before - self.merged.values().map(Vec::len).sum::<usize>()
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "cameras_before": self.cameras_before,
            "cameras_after": self.cameras_after(),
        })
    }
}

/// Everything that makes two cameras the same camera for the run: model, width, height, the
/// parameters' bits, the prior flag, held fixed.
type CameraIdentity = (CameraModelId, u64, u64, Vec<u64>, bool, bool);

fn identity(camera: &Camera, known: bool) -> CameraIdentity {
    (
        camera.model,
        camera.width,
        camera.height,
        camera.params.iter().map(|p| p.to_bits()).collect(),
        camera.has_prior_focal_length,
        known,
    )
}

/// Points every image of `graph` whose camera equals an earlier one (see the module docs) at that
/// camera and removes the duplicates from `graph.cameras`. Only the cameras in `imported` (those
/// that came with a `[run] database`) take part: cameras made by the run's own extraction already
/// follow `[features] intrinsics_mode`, and a user who asked for `per-image` keeps one per image.
pub fn merge_identical_cameras(
    graph: &mut CorrespondenceGraph,
    known: &BTreeSet<CameraId>,
    imported: &BTreeSet<CameraId>,
) -> MergedCameras {
    let mut result = MergedCameras { cameras_before: graph.cameras.len(), merged: BTreeMap::new() };
    let mut first_of: BTreeMap<CameraIdentity, CameraId> = BTreeMap::new();
    let mut target: BTreeMap<CameraId, CameraId> = BTreeMap::new();
    for (&id, camera) in graph.cameras.iter().filter(|(id, _)| imported.contains(id)) {
        let keep = *first_of.entry(identity(camera, known.contains(&id))).or_insert(id);
        if keep != id {
            target.insert(id, keep);
            result.merged.entry(keep).or_default().push(id);
        }
    }
    for image in graph.images.values_mut() {
        if let Some(&keep) = target.get(&image.camera_id) {
            image.camera_id = keep;
        }
    }
    graph.cameras.retain(|id, _| !target.contains_key(id));
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use gluemap_core::scene::{CameraModelId, GraphImage};

    fn graph(cameras: Vec<Camera>) -> CorrespondenceGraph {
        let mut g = CorrespondenceGraph::default();
        for c in cameras {
            let id = c.camera_id;
            g.images.insert(
                id,
                GraphImage { image_id: id, name: format!("{id}.jpg"), camera_id: id, keypoints: Vec::new() },
            );
            g.cameras.insert(id, c);
        }
        g
    }

    fn guess(id: CameraId, w: u64, h: u64) -> Camera {
        Camera::new(id, CameraModelId::SimpleRadial, 1.2 * w.max(h) as f64, w, h)
    }

    #[test]
    fn only_cameras_equal_in_everything_are_merged() {
        let mut exif = guess(5, 1600, 1200);
        exif.params[0] = 2000.0;
        exif.has_prior_focal_length = true;
        let mut exif_same = exif.clone();
        exif_same.camera_id = 6;
        let mut exif_zoomed = exif.clone();
        exif_zoomed.camera_id = 7;
        exif_zoomed.params[0] = 2400.0;
        let mut guessed_but_flagged = guess(8, 1600, 1200);
        guessed_but_flagged.has_prior_focal_length = true;
        let mut g = graph(vec![
            guess(1, 1600, 1200),
            guess(2, 1600, 1200),
            guess(3, 1200, 1600), // portrait: another size
            guess(4, 1600, 1200),
            exif,
            exif_same,
            exif_zoomed,
            guessed_but_flagged,
            guess(9, 1600, 1200), // held fixed by the run
        ]);
        let known: BTreeSet<CameraId> = [9].into();
        let imported: BTreeSet<CameraId> = g.cameras.keys().copied().collect();
        let m = merge_identical_cameras(&mut g, &known, &imported);
        assert_eq!(m.merged, BTreeMap::from([(1, vec![2, 4]), (5, vec![6])]));
        assert_eq!((m.cameras_before, m.cameras_after()), (9, 6));
        assert_eq!(g.cameras.keys().copied().collect::<Vec<_>>(), vec![1, 3, 5, 7, 8, 9]);
        let camera_of: Vec<CameraId> = g.images.values().map(|im| im.camera_id).collect();
        assert_eq!(camera_of, vec![1, 1, 3, 1, 5, 5, 7, 8, 9]);
    }

    #[test]
    fn distinct_cameras_are_left_alone() {
        let mut g = graph(vec![guess(1, 640, 480), guess(2, 800, 600)]);
        let before = g.clone();
        let m = merge_identical_cameras(&mut g, &BTreeSet::new(), &[1, 2].into());
        assert!(m.merged.is_empty());
        assert_eq!(g, before);
    }

    #[test]
    fn cameras_the_run_extracted_itself_are_left_alone() {
        // Cameras 1 and 2 came with the imported database, 3 and 4 from `per-image` extraction.
        let mut g = graph((1..=4).map(|id| guess(id, 640, 480)).collect());
        let m = merge_identical_cameras(&mut g, &BTreeSet::new(), &[1, 2].into());
        assert_eq!(m.merged, BTreeMap::from([(1, vec![2])]));
        assert_eq!(g.cameras.keys().copied().collect::<Vec<_>>(), vec![1, 3, 4]);
    }
}
