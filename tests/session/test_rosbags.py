"""rosbags, an independent implementation, reads what we write, and we read what it writes."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from occlugrasp_cli.session import open_session
from occlugrasp_cli.transforms import make_transform, matrix_to_quat_xyzw

from ..conftest import SMALL


def test_rosbags_reads_our_sessions(make_session) -> None:
    truth = make_session()
    with AnyReader([truth.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        topics = {c.topic: c for c in reader.connections}
        assert topics["/camera/camera/depth/image_rect_raw"].msgtype == "sensor_msgs/msg/Image"
        assert topics["/joint_states"].msgcount == len(truth.joint_stamps_ns)
        images = [
            reader.deserialize(raw, conn.msgtype)
            for conn, _, raw in reader.messages(connections=[topics["/camera/camera/depth/image_rect_raw"]])
        ]
        assert len(images) == len(truth.depths)
        img = images[2]
        assert (img.width, img.height, img.encoding) == (80, 60, "16UC1")
        depth = np.frombuffer(img.data.tobytes(), dtype="<u2").reshape(60, 80) / 1000.0
        np.testing.assert_allclose(depth, truth.depths[2], atol=0.5e-3 + 1e-9)
        tf = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages([topics["/tf_static"]])]
        assert tf[0].transforms[0].child_frame_id == "camera_depth_optical_frame"
        js = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages([topics["/joint_states"]])]
        np.testing.assert_allclose(js[5].position[:7], truth.joints[5])


@pytest.mark.parametrize("bare", [False, True])
def test_we_read_sessions_written_by_rosbags(tmp_path, make_session, bare: bool) -> None:
    """A handheld-camera session (tf poses, no joints) written by rosbags' own writer."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    Image = store.types["sensor_msgs/msg/Image"]
    Info = store.types["sensor_msgs/msg/CameraInfo"]
    TFMessage = store.types["tf2_msgs/msg/TFMessage"]
    TS = store.types["geometry_msgs/msg/TransformStamped"]
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    Tr, V3, Q = (store.types[f"geometry_msgs/msg/{n}"] for n in ("Transform", "Vector3", "Quaternion"))
    ROI = store.types["sensor_msgs/msg/RegionOfInterest"]

    path = tmp_path / "handheld"
    rng = np.random.default_rng(3)
    poses, depths = [], []
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        c_img = w.add_connection("/camera/depth/image_rect_raw", Image.__msgtype__, typestore=store)
        c_info = w.add_connection("/camera/depth/camera_info", Info.__msgtype__, typestore=store)
        c_tf = w.add_connection("/tf", TFMessage.__msgtype__, typestore=store)
        for k in range(4):
            stamp = 5_000_000_000 + k * 33_000_000
            hdr = Header(stamp=Time(sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id="cam_optical")
            mm = rng.integers(400, 3000, size=(SMALL.height, SMALL.width)).astype("<u2")
            mm[0, :5] = 0
            depths.append(mm / 1000.0)
            img = Image(
                header=hdr,
                height=SMALL.height,
                width=SMALL.width,
                encoding="16UC1",
                is_bigendian=0,
                step=SMALL.width * 2,
                data=np.frombuffer(mm.tobytes(), dtype=np.uint8),
            )
            k_ = np.array([SMALL.fx, 0, SMALL.cx, 0, SMALL.fy, SMALL.cy, 0, 0, 1.0])
            info = Info(
                header=hdr,
                height=SMALL.height,
                width=SMALL.width,
                distortion_model="plumb_bob",
                d=np.zeros(5),
                k=k_,
                r=np.eye(3).ravel(),
                p=np.zeros(12),
                binning_x=0,
                binning_y=0,
                roi=ROI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
            )
            T = make_transform(rng.normal(size=3), rng.normal(size=4))
            poses.append(T)
            qx, qy, qz, qw = matrix_to_quat_xyzw(T[:3, :3])
            ts = TS(
                header=Header(stamp=hdr.stamp, frame_id="map"),
                child_frame_id="cam_optical",
                transform=Tr(
                    translation=V3(x=T[0, 3], y=T[1, 3], z=T[2, 3]), rotation=Q(x=qx, y=qy, z=qz, w=qw)
                ),
            )
            w.write(c_tf, stamp, store.serialize_cdr(TFMessage(transforms=[ts]), TFMessage.__msgtype__))
            w.write(c_info, stamp, store.serialize_cdr(info, Info.__msgtype__))
            w.write(c_img, stamp, store.serialize_cdr(img, Image.__msgtype__))

    target = next(path.glob("*.mcap")) if bare else path
    session = open_session(target)
    assert session.pose_source == "tf" and session.world_frame == "map"
    frames = list(session.frames())
    assert len(frames) == 4
    for k, f in enumerate(frames):
        np.testing.assert_allclose(f.T_world_camera, poses[k], atol=1e-9)
        np.testing.assert_allclose(f.depth, depths[k], atol=1e-6)
        assert f.joints is None
    assert frames[0].depth[0, 0] == 0.0
