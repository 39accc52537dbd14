//! The data of one star: its centre, its members with their verified matches to the centre,
//! and the star's points, one per centre keypoint.
//!
//! Every star point is a keypoint of the centre image; its track is the list of member
//! keypoints matched to it by the verified pairs `(centre, member)`. The tracks are stored
//! compressed by centre keypoint (CSR): the entries of centre keypoint `i` are
//! `entries[start[i]..start[i + 1]]`, ascending by member. An entry is *active* when its
//! member is registered and the observation reprojects within the threshold; the centre's own
//! observation of a point is always part of it.

use gluemap_core::scene::{Camera, CorrespondenceGraph, ImageId, Rigid3};
use nalgebra::{Vector2, Vector3};

use crate::error::StarError;

/// The centre image of a star: pose identity by definition (the star frame is its camera frame).
#[derive(Debug, Clone)]
pub(crate) struct Centre<'g> {
    pub image_id: ImageId,
    pub camera: Camera,
    pub keypoints: &'g [Vector2<f64>],
    /// Normalized (undistorted) coordinates per centre keypoint; NaN where the keypoint has no
    /// track or does not undistort.
    pub normalized: Vec<Vector2<f64>>,
}

/// A non-centre member of the star.
#[derive(Debug, Clone)]
pub(crate) struct Member<'g> {
    pub image_id: ImageId,
    pub camera: Camera,
    pub keypoints: &'g [Vector2<f64>],
    /// Verified inlier matches `[centre keypoint, member keypoint]`, ascending by centre
    /// keypoint, at most one per centre keypoint, indices checked against both images.
    pub matches: Vec<[u32; 2]>,
    /// Normalized coordinates of the member keypoint of each match (NaN where it does not
    /// undistort).
    pub normalized: Vec<Vector2<f64>>,
    /// `cam_member_from_cam_centre` of the verified pair (unit translation), if known.
    pub relative_pose: Option<Rigid3>,
    /// `cam_member_from_star` once registered.
    pub pose: Option<Rigid3>,
}

/// One observation of a star point by a member.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TrackEntry {
    /// Index into the star's member list (centre excluded).
    pub member: u32,
    /// Keypoint index in the member image.
    pub keypoint: u32,
    pub active: bool,
}

/// The star's tracks and points, indexed by centre keypoint.
#[derive(Debug, Clone)]
pub(crate) struct StarTracks {
    pub start: Vec<u32>,
    pub entries: Vec<TrackEntry>,
    /// The point of centre keypoint `i` in the star frame, once triangulated.
    pub xyz: Vec<Option<Vector3<f64>>>,
}

impl StarTracks {
    /// The track entries of centre keypoint `i`.
    pub fn entries_of(&self, i: usize) -> std::ops::Range<usize> {
        self.start[i] as usize..self.start[i + 1] as usize
    }

    pub fn num_centre_keypoints(&self) -> usize {
        self.xyz.len()
    }

    /// Number of triangulated points with at least one active member observation.
    pub fn num_points(&self) -> usize {
        (0..self.num_centre_keypoints())
            .filter(|&i| self.xyz[i].is_some() && self.entries[self.entries_of(i)].iter().any(|e| e.active))
            .count()
    }
}

/// The centre, the members (in star order, duplicates and the centre itself skipped) and the
/// tracks of a star. Members without a verified pair with the centre are kept with no matches
/// (they are never registered).
pub(crate) fn build_star<'g>(
    graph: &'g CorrespondenceGraph,
    members: &[ImageId],
) -> Result<(Centre<'g>, Vec<Member<'g>>, StarTracks), StarError> {
    let centre_id = *members.first().ok_or(StarError::Empty)?;
    let centre_image =
        graph.images.get(&centre_id).ok_or(StarError::UnknownImage { centre: centre_id, image: centre_id })?;
    let centre_camera = graph.cameras.get(&centre_image.camera_id).ok_or(StarError::UnknownCamera {
        centre: centre_id,
        image: centre_id,
        camera: centre_image.camera_id,
    })?;
    let num_centre_kp = centre_image.keypoints.len();

    let mut out: Vec<Member<'g>> = Vec::with_capacity(members.len().saturating_sub(1));
    for &id in &members[1..] {
        if id == centre_id || out.iter().any(|m| m.image_id == id) {
            continue;
        }
        let image = graph.images.get(&id).ok_or(StarError::UnknownImage { centre: centre_id, image: id })?;
        let camera = graph.cameras.get(&image.camera_id).ok_or(StarError::UnknownCamera {
            centre: centre_id,
            image: id,
            camera: image.camera_id,
        })?;
        let num_member_kp = image.keypoints.len();
        let mut matches: Vec<[u32; 2]> = Vec::new();
        let mut relative_pose = None;
        if let Some((pair, swapped)) = graph.pair(centre_id, id) {
            matches.reserve(pair.inlier_matches.len());
            for m in &pair.inlier_matches {
                let [c, k] = if swapped { [m[1], m[0]] } else { *m };
                if (c as usize) < num_centre_kp && (k as usize) < num_member_kp {
                    matches.push([c, k]);
                }
            }
            matches.sort_unstable();
            matches.dedup_by_key(|m| m[0]);
            relative_pose = graph.relative_pose(centre_id, id).filter(|p| p.is_finite());
        }
        let normalized = matches
            .iter()
            .map(|m| camera.cam_from_img(&image.keypoints[m[1] as usize]).unwrap_or(Vector2::repeat(f64::NAN)))
            .collect();
        out.push(Member {
            image_id: id,
            camera: camera.clone(),
            keypoints: &image.keypoints,
            matches,
            normalized,
            relative_pose,
            pose: None,
        });
    }

    // CSR over centre keypoints; entries of a keypoint ascending by member (filled in member order).
    let mut start = vec![0u32; num_centre_kp + 1];
    for m in &out {
        for mt in &m.matches {
            start[mt[0] as usize + 1] += 1;
        }
    }
    for i in 0..num_centre_kp {
        start[i + 1] += start[i];
    }
    let mut fill: Vec<u32> = start[..num_centre_kp].to_vec();
    let mut entries = vec![TrackEntry { member: 0, keypoint: 0, active: false }; start[num_centre_kp] as usize];
    for (mi, m) in out.iter().enumerate() {
        for mt in &m.matches {
            let slot = &mut fill[mt[0] as usize];
            entries[*slot as usize] = TrackEntry { member: mi as u32, keypoint: mt[1], active: false };
            *slot += 1;
        }
    }
    let normalized = (0..num_centre_kp)
        .map(|i| {
            if start[i + 1] > start[i] {
                centre_camera.cam_from_img(&centre_image.keypoints[i]).unwrap_or(Vector2::repeat(f64::NAN))
            } else {
                Vector2::repeat(f64::NAN)
            }
        })
        .collect();
    let centre =
        Centre { image_id: centre_id, camera: centre_camera.clone(), keypoints: &centre_image.keypoints, normalized };
    let tracks = StarTracks { start, entries, xyz: vec![None; num_centre_kp] };
    Ok((centre, out, tracks))
}
