"""Write a small COLMAP database with pycolmap 4.2.1 that uses every table and column.

Usage: db_synthetic.py DATABASE

Contents: 4 cameras of different models (one with a prior focal length), a rig with a posed
camera sensor and an unposed IMU sensor plus trivial rigs, a frame with two images, 5 images,
keypoints with 2, 4 and 6 columns (one image with none), SIFT and ALIKED descriptors, matches
(one pair empty, one pair written swapped), two-view geometries with every optional field
(F, E, H, cam2_from_cam1, camera1, camera2) or none of them, written in both orientations, and
pose priors with and without position, covariance and gravity.
"""
import sys

import numpy as np
import pycolmap

CAMERA = pycolmap.SensorType.CAMERA


def main():
    rng = np.random.default_rng(7)
    db = pycolmap.Database.open(sys.argv[1])

    cams = [
        pycolmap.Camera(model="SIMPLE_RADIAL", width=1536, height=1024, params=[1843.2, 768.0, 512.0, -0.0123]),
        pycolmap.Camera(model="OPENCV", width=640, height=480, params=rng.normal(size=8).tolist()),
        pycolmap.Camera(model="PINHOLE", width=800, height=600, params=[700.0, 701.5, 400.25, 299.75]),
        pycolmap.Camera(model="OPENCV_FISHEYE", width=1000, height=1000, params=rng.normal(size=8).tolist()),
    ]
    cams[2].has_prior_focal_length = True
    cam_ids = [db.write_camera(c) for c in cams]

    # Rig 1: camera 1 (reference) + camera 2 (posed) + an IMU without pose.
    rig = pycolmap.Rig()
    rig.add_ref_sensor(pycolmap.sensor_t(CAMERA, cam_ids[0]))
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    rig.add_sensor(
        pycolmap.sensor_t(CAMERA, cam_ids[1]), pycolmap.Rigid3d(pycolmap.Rotation3d(q), rng.normal(size=3))
    )
    rig.add_sensor(pycolmap.sensor_t(pycolmap.SensorType.IMU, 3), None)
    rig1 = db.write_rig(rig)
    trivial_rigs = []
    for cid in cam_ids[2:]:
        r = pycolmap.Rig()
        r.add_ref_sensor(pycolmap.sensor_t(CAMERA, cid))
        trivial_rigs.append(db.write_rig(r))

    names = ["rig/left/0001.jpg", "rig/right/0001.jpg", "single.png", "fish eye.jpg", "no_features.jpg"]
    cam_of = [cam_ids[0], cam_ids[1], cam_ids[2], cam_ids[3], cam_ids[2]]
    image_ids = [db.write_image(pycolmap.Image(name=n, camera_id=c)) for n, c in zip(names, cam_of)]

    frame = pycolmap.Frame()
    frame.rig_id = rig1
    frame.add_data_id(pycolmap.data_t(pycolmap.sensor_t(CAMERA, cam_ids[0]), image_ids[0]))
    frame.add_data_id(pycolmap.data_t(pycolmap.sensor_t(CAMERA, cam_ids[1]), image_ids[1]))
    db.write_frame(frame)
    for k, rid in ((2, trivial_rigs[0]), (3, trivial_rigs[1]), (4, trivial_rigs[0])):
        f = pycolmap.Frame()
        f.rig_id = rid
        f.add_data_id(pycolmap.data_t(pycolmap.sensor_t(CAMERA, cam_of[k]), image_ids[k]))
        db.write_frame(f)

    n = [40, 30, 25, 20]
    widths = [6, 4, 2, 6]
    for k in range(4):
        kp = rng.uniform(0, 600, size=(n[k], widths[k])).astype(np.float32)
        db.write_keypoints(image_ids[k], kp)
    db.write_keypoints(image_ids[4], np.zeros((0, 6), dtype=np.float32))
    for k in range(3):
        d = rng.integers(0, 256, size=(n[k], 128), dtype=np.uint8)
        db.write_descriptors(image_ids[k], pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT, d))
    aliked = rng.normal(size=(n[3], 32)).astype(np.float32)
    db.write_descriptors(
        image_ids[3],
        pycolmap.FeatureDescriptors.from_float(
            pycolmap.FeatureDescriptorsFloat(pycolmap.FeatureExtractorType.ALIKED_N32, aliked)
        ),
    )

    def rand_matches(a, b, m):
        return np.stack([rng.integers(0, n[a], m), rng.integers(0, n[b], m)], axis=1).astype(np.uint32)

    db.write_matches(image_ids[0], image_ids[1], rand_matches(0, 1, 12))
    db.write_matches(image_ids[2], image_ids[0], rand_matches(2, 0, 7))  # swapped on write
    db.write_matches(image_ids[1], image_ids[3], np.zeros((0, 2), dtype=np.uint32))
    db.write_matches(image_ids[2], image_ids[3], rand_matches(2, 3, 5))

    g = pycolmap.TwoViewGeometry()
    g.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
    g.inlier_matches = rand_matches(0, 1, 8)
    g.F = rng.normal(size=(3, 3))
    g.E = rng.normal(size=(3, 3))
    g.H = rng.normal(size=(3, 3))
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    g.cam2_from_cam1 = pycolmap.Rigid3d(pycolmap.Rotation3d(q), rng.normal(size=3))
    g.camera1 = db.read_camera(cam_ids[0])
    g.camera2 = db.read_camera(cam_ids[1])
    db.write_two_view_geometry(image_ids[0], image_ids[1], g)

    g2 = pycolmap.TwoViewGeometry()
    g2.config = pycolmap.TwoViewGeometryConfiguration.PLANAR_OR_PANORAMIC
    g2.inlier_matches = rand_matches(2, 0, 4)
    g2.H = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    g2.camera1 = db.read_camera(cam_ids[2])
    db.write_two_view_geometry(image_ids[2], image_ids[0], g2)  # stored inverted

    g3 = pycolmap.TwoViewGeometry()
    g3.config = pycolmap.TwoViewGeometryConfiguration.DEGENERATE
    db.write_two_view_geometry(image_ids[1], image_ids[3], g3)

    g4 = pycolmap.TwoViewGeometry()
    g4.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED_RIG
    g4.inlier_matches = rand_matches(2, 3, 3)
    g4.F = rng.normal(size=(3, 3))
    db.write_two_view_geometry(image_ids[2], image_ids[3], g4)

    p = pycolmap.PosePrior()
    p.corr_data_id = pycolmap.data_t(pycolmap.sensor_t(CAMERA, cam_ids[0]), image_ids[0])
    p.position = np.array([47.3769, 8.5417, 400.0])
    p.position_covariance = rng.normal(size=(3, 3))
    p.gravity = np.array([0.0, 0.1, -0.99])
    p.coordinate_system = pycolmap.PosePriorCoordinateSystem.WGS84
    db.write_pose_prior(p)
    p2 = pycolmap.PosePrior()
    p2.corr_data_id = pycolmap.data_t(pycolmap.sensor_t(CAMERA, cam_ids[2]), image_ids[2])
    p2.position = np.array([1.0, -2.0, 3.5])
    p2.coordinate_system = pycolmap.PosePriorCoordinateSystem.CARTESIAN
    db.write_pose_prior(p2)
    db.close()


if __name__ == "__main__":
    main()
