"""JSON Schemas under Foxglove's schema names (foxglove-sdk schemas/jsonschema), so Foxglove's panels show them,
plus the package's own schemas for raw CAN and decoded PiPER state."""

from __future__ import annotations

TIME = {
    "type": "object",
    "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
}
VECTOR3 = {
    "type": "object",
    "title": "foxglove.Vector3",
    "properties": {k: {"type": "number"} for k in "xyz"},
}
QUATERNION = {
    "type": "object",
    "title": "foxglove.Quaternion",
    "properties": {k: {"type": "number"} for k in "xyzw"},
}
FRAME_TRANSFORM = {
    "title": "foxglove.FrameTransform",
    "description": "A transform between two reference frames in 3D space",
    "type": "object",
    "properties": {
        "timestamp": TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": VECTOR3,
        "rotation": QUATERNION,
    },
}
POSE = {"type": "object", "title": "foxglove.Pose", "properties": {"position": VECTOR3, "orientation": QUATERNION}}
# What the safety layer changed in a command (robot_piper.safety.Clamp); deltawam's deploy log uses it too.
CLAMP = {
    "type": "object",
    "properties": {
        "kind": {"type": "string", "description": "limit, step or gripper"},
        "joint": {"type": "string"},
        "raw": {"type": "number"},
        "safe": {"type": "number"},
    },
}
MOTOR = {
    "type": "object",
    "properties": {
        "voltage_v": {"type": "number"},
        "driver_temp_c": {"type": "number"},
        "motor_temp_c": {"type": "number"},
        "faults": {"type": "array", "items": {"type": "string"}},
    },
}

SCHEMAS: dict[str, dict] = {
    "foxglove.FrameTransforms": {
        "title": "foxglove.FrameTransforms",
        "description": "An array of FrameTransform messages",
        "type": "object",
        "properties": {"transforms": {"type": "array", "items": FRAME_TRANSFORM}},
    },
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame",
        "description": "A timestamped pose for an object or reference frame in 3D space",
        "type": "object",
        "properties": {"timestamp": TIME, "frame_id": {"type": "string"}, "pose": POSE},
    },
    "foxglove.CompressedImage": {
        "title": "foxglove.CompressedImage",
        "description": "A compressed image",
        "type": "object",
        "properties": {
            "timestamp": TIME,
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": {"type": "string"},
        },
    },
    "foxglove.Log": {
        "title": "foxglove.Log",
        "description": "A log message",
        "type": "object",
        "properties": {
            "timestamp": TIME,
            "level": {"type": "integer", "description": "0 unknown, 1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0},
        },
    },
    "piper.CanFrame": {
        "title": "piper.CanFrame",
        "type": "object",
        "properties": {
            "t": {"type": "number", "description": "bus timestamp, s"},
            "id": {"type": "integer"},
            "dlc": {"type": "integer"},
            "data_hex": {"type": "string"},
            "is_error": {"type": "boolean"},
        },
    },
    "piper.JointState": {
        "title": "piper.JointState",
        "type": "object",
        "properties": {
            "name": {"type": "array", "items": {"type": "string"}},
            "position": {"type": "array", "items": {"type": "number"}, "description": "rad; gripper opening m"},
            "velocity": {"type": "array", "items": {"type": "number"}, "description": "rad/s"},
            "current": {"type": "array", "items": {"type": "number"}, "description": "A"},
            "enabled": {"type": "array", "items": {"type": "boolean"}},
            "feedback_age_s": {"type": "number"},
        },
    },
    "piper.Status": {
        "title": "piper.Status",
        "type": "object",
        "properties": {
            "ctrl_mode": {"type": "integer"},
            "arm_status": {"type": "integer"},
            "arm_status_name": {"type": "string"},
            "mode_feed": {"type": "integer"},
            "motion_status": {"type": "integer"},
            "joint_limit_exceeded": {"type": "array", "items": {"type": "boolean"}},
            "joint_comm_error": {"type": "array", "items": {"type": "boolean"}},
            "motors": {"type": "array", "items": MOTOR, "description": "per joint; fields null until reported"},
            "gripper_faults": {"type": "array", "items": {"type": "string"}},
        },
    },
    "piper.Command": {
        "title": "piper.Command",
        "type": "object",
        "properties": {
            "raw": {"type": "array", "items": {"type": "number"}},
            "safe": {"type": "array", "items": {"type": "number"}},
            "clamps": {"type": "array", "items": CLAMP},
        },
    },
    "piper.IK": {
        "title": "piper.IK",
        "type": "object",
        "properties": {
            "target": POSE,
            "q": {"type": "array", "items": {"type": "number"}},
            "reachable": {"type": "boolean"},
            "position_error_m": {"type": "number"},
            "orientation_error_rad": {"type": "number"},
            "iterations": {"type": "integer"},
            "message": {"type": "string"},
        },
    },
    # The 3D panel's URDF layer reads a robot description from a topic of this type (the ROS name; JSON encoded).
    "std_msgs/String": {
        "title": "std_msgs/String",
        "type": "object",
        "properties": {"data": {"type": "string", "description": "the URDF, XML"}},
    },
}

LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "critical": 5}


def foxglove_problems(schema: dict, where: str = "") -> list[str]:
    """What Foxglove's JSON-schema parser (the app's, and its open-source fork's) cannot read, so that it drops the
    whole topic: an object without properties, an array of arrays."""
    problems = []
    if schema.get("type") == "object":
        if not schema.get("properties"):
            problems.append(f"{where or 'root'}: an object without properties")
        for name, sub in schema.get("properties", {}).items():
            problems += foxglove_problems(sub, f"{where}.{name}")
    elif schema.get("type") == "array":
        items = schema.get("items", {})
        if items.get("type") == "array":
            problems.append(f"{where}: an array of arrays")
        problems += foxglove_problems(items, f"{where}[]")
    return problems
