import json

import pytest
from mcap.reader import make_reader
from robot_piper.cameras import CameraConfig, CameraRig, SyntheticCamera
from robot_piper.dh import pose_matrix
from robot_piper.kinematics import PiperKinematics
from robot_piper.recorder import TOPICS, McapRecorder
from robot_piper.recording import SessionRecording
from robot_piper.safety import SafetyError


def test_recording_reads_back_with_channels_schemas_and_counts(session, tmp_path):
    path = tmp_path / "run.mcap"
    rig = CameraRig(
        [
            SyntheticCamera(CameraConfig("front", "synthetic", 64, 48)),
            SyntheticCamera(CameraConfig("wrist", "synthetic", 64, 48)),
        ],
        rate_hz=20,
    )
    with McapRecorder(path) as rec, rig, SessionRecording(session, rec, PiperKinematics(), rig, state_hz=50):
        arm = session.arm
        arm.enable()
        arm.move_to([0.2, 0.6, -0.5, 0.0, 0.3, 0.0], timeout_s=10)
        arm.move_pose(session.arm.kinematics.fk(arm.last_target_rad))
        arm.move_joints([9.0, 0.6, -0.5, 0.0, 0.3, 0.0])  # clamped: a clamp in /log and /piper/command
        with pytest.raises(SafetyError, match="refused"):  # inside the box, beyond reach: IK says so, arm held
            arm.move_pose(pose_matrix((0.6, 0.6, 0.7), (0.0, 0.0, 0.0)))
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        for topic, schema in TOPICS.items():
            assert channels[topic] == schema
        assert channels["/camera/front/compressed"] == "foxglove.CompressedImage"
        assert channels["/tf"] == "foxglove.FrameTransforms" and channels["/log"] == "foxglove.Log"
        assert counts["/piper/can/rx"] > 100 and counts["/piper/can/tx"] > 10
        assert counts["/piper/joint_state"] >= 5 and counts["/tf"] >= 5
        iks = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/piper/ik"])]
        assert [ik["reachable"] for ik in iks] == [True, False]
        assert counts["/piper/command"] >= 3 and counts["/piper/target_pose"] >= 1
        assert counts["/camera/front/compressed"] >= 2 and counts["/camera/wrist/compressed"] >= 2
        assert counts["/log"] >= 2
        assert metadata["piper"]["firmware"] == "S-V1.8-8"
        assert "joint1" in json.loads(metadata["piper"]["firmware_limits"])
        assert attachments["piper.urdf"].startswith(b"<?xml") and b'<robot name="piper">' in attachments["piper.urdf"]
        (description,) = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/robot_description"])]
        assert description["data"].encode() == attachments["piper.urdf"]  # the 3D panel's URDF layer reads the topic
        logs = [json.loads(m.data) for _, ch, m in reader.iter_messages(topics=["/log"])]
        assert any("clamp limit joint1: raw 9.00000" in entry["message"] for entry in logs)
        assert all(set(entry) >= {"timestamp", "level", "message"} for entry in logs)
        commands = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/piper/command"])]
        assert any(c["raw"][0] == 9.0 and c["safe"][0] < 2.62 for c in commands)
        tf = json.loads(next(m for _, _, m in reader.iter_messages(topics=["/tf"])).data)
        assert {t["child_frame_id"] for t in tf["transforms"]} >= {"link1", "link6", "tcp"}
        image = json.loads(next(m for _, _, m in reader.iter_messages(topics=["/camera/front/compressed"])).data)
        assert image["format"] == "jpeg" and len(image["data"]) > 100


def test_every_schema_is_one_foxglove_parses_and_every_message_fits_it(session, tmp_path):
    import jsonschema
    from robot_piper.foxglove_schemas import SCHEMAS, foxglove_problems

    assert {name: foxglove_problems(s) for name, s in SCHEMAS.items() if foxglove_problems(s)} == {}
    path = tmp_path / "run.mcap"
    with McapRecorder(path) as rec, SessionRecording(session, rec, PiperKinematics(), None, state_hz=50):
        session.arm.enable()
        session.arm.move_joints([9.0, 0.6, -0.5, 0.0, 0.3, 0.0])  # a clamp
    with path.open("rb") as f:
        seen = set()
        validators = {}  # one per schema: building one checks the schema (slow)
        for schema, _, message in make_reader(f).iter_messages():
            if schema.id not in validators:
                spec = json.loads(schema.data)
                validators[schema.id] = jsonschema.validators.validator_for(spec)(spec)
            validator = validators[schema.id]
            payload = json.loads(message.data, parse_constant=lambda c, n=schema.name: pytest.fail(f"{c} in {n}"))
            validator.validate(payload)
            seen.add(schema.name)
    assert {"piper.Status", "piper.Command", "piper.JointState"} <= seen
