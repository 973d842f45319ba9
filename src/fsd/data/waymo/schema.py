"""Names of the Waymo Open Dataset v2 components and columns we read and write, and the label enums.

Layout: ``{root}/{split}/{component}/{segment_context_name}.parquet``; columns are the v2 release's flattened
names
(``key.*`` then ``[ComponentClass].field.subfield``).
"""

from __future__ import annotations

LIDAR = "lidar"
LIDAR_CALIBRATION = "lidar_calibration"
LIDAR_POSE = "lidar_pose"
VEHICLE_POSE = "vehicle_pose"
LIDAR_BOX = "lidar_box"
STATS = "stats"
COMPONENTS = (LIDAR, LIDAR_CALIBRATION, LIDAR_POSE, VEHICLE_POSE, LIDAR_BOX, STATS)

KEY_SEGMENT = "key.segment_context_name"
KEY_TIMESTAMP = "key.frame_timestamp_micros"
KEY_LASER = "key.laser_name"
KEY_OBJECT = "key.laser_object_id"


def range_image_column(component_class: str, return_index: int, field: str) -> str:
    """E.g. ``[LiDARComponent].range_image_return1.values``; ``return_index`` is 1 or 2, field values /
    shape."""
    return f"[{component_class}].range_image_return{return_index}.{field}"


LIDAR_CLASS = "LiDARComponent"
LIDAR_POSE_CLASS = "LiDARPoseComponent"
RI1_VALUES = range_image_column(LIDAR_CLASS, 1, "values")
RI1_SHAPE = range_image_column(LIDAR_CLASS, 1, "shape")
RI2_VALUES = range_image_column(LIDAR_CLASS, 2, "values")
RI2_SHAPE = range_image_column(LIDAR_CLASS, 2, "shape")
POSE_VALUES = range_image_column(LIDAR_POSE_CLASS, 1, "values")
POSE_SHAPE = range_image_column(LIDAR_POSE_CLASS, 1, "shape")

CALIB_EXTRINSIC = "[LiDARCalibrationComponent].extrinsic.transform"
CALIB_INCL_MIN = "[LiDARCalibrationComponent].beam_inclination.min"
CALIB_INCL_MAX = "[LiDARCalibrationComponent].beam_inclination.max"
CALIB_INCL_VALUES = "[LiDARCalibrationComponent].beam_inclination.values"

VEHICLE_POSE_TRANSFORM = "[VehiclePoseComponent].world_from_vehicle.transform"

_BOX = "[LiDARBoxComponent]"
BOX_CENTER = (f"{_BOX}.box.center.x", f"{_BOX}.box.center.y", f"{_BOX}.box.center.z")
BOX_SIZE = (f"{_BOX}.box.size.x", f"{_BOX}.box.size.y", f"{_BOX}.box.size.z")
BOX_HEADING = f"{_BOX}.box.heading"
BOX_TYPE = f"{_BOX}.type"
BOX_NUM_POINTS = f"{_BOX}.num_lidar_points_in_box"
BOX_NUM_TOP_POINTS = f"{_BOX}.num_top_lidar_points_in_box"
BOX_SPEED = (f"{_BOX}.speed.x", f"{_BOX}.speed.y", f"{_BOX}.speed.z")
BOX_ACCEL = (f"{_BOX}.acceleration.x", f"{_BOX}.acceleration.y", f"{_BOX}.acceleration.z")
BOX_DIFFICULTY = f"{_BOX}.difficulty_level.detection"
BOX_TRACKING_DIFFICULTY = f"{_BOX}.difficulty_level.tracking"

STATS_TIME_OF_DAY = "[StatsComponent].time_of_day"
STATS_LOCATION = "[StatsComponent].location"
STATS_WEATHER = "[StatsComponent].weather"

# lidar.LaserName
LASER_NAMES = {1: "TOP", 2: "FRONT", 3: "SIDE_LEFT", 4: "SIDE_RIGHT", 5: "REAR"}
TOP = 1

# box.BoxType: proto names and the short names the metrics and configs use.
TYPE_NAMES = {0: "TYPE_UNKNOWN", 1: "TYPE_VEHICLE", 2: "TYPE_PEDESTRIAN", 3: "TYPE_SIGN", 4: "TYPE_CYCLIST"}
CLASS_NAMES = {0: "Unknown", 1: "Vehicle", 2: "Pedestrian", 3: "Sign", 4: "Cyclist"}
TYPE_OF_CLASS = {name: t for t, name in CLASS_NAMES.items()} | {name: t for t, name in TYPE_NAMES.items()}
