"""Which benchmark class a gsf category is scored as, for the nuScenes and Waymo protocols.

gsf datasets keep their source's category names: the synthetic world and KITTI write short
names ("car", "pedestrian", "cyclist"), converted nuScenes logs the devkit's general
categories ("vehicle.car", "human.pedestrian.adult"), converted Argoverse 2 logs AV2's
categories in lower case ("regular_vehicle", "construction_cone"). Each protocol scores its
own classes, so every kind of name is mapped here, once; a category a protocol has no class
for is left out of that protocol (neither ground truth nor detection), as the benchmarks' own
tools do with classes outside their challenge.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

# The nuScenes detection challenge's classes and their evaluation ranges in metres from the
# ego (nuscenes-devkit, configs/detection_cvpr_2019.json).
NUSCENES_CLASS_RANGE: dict[str, float] = {
    "car": 50.0,
    "truck": 50.0,
    "bus": 50.0,
    "trailer": 50.0,
    "construction_vehicle": 50.0,
    "pedestrian": 40.0,
    "motorcycle": 40.0,
    "bicycle": 40.0,
    "traffic_cone": 30.0,
    "barrier": 30.0,
}

# general nuScenes categories as the devkit maps them to detection classes
_NUSCENES_GENERAL = {
    "vehicle.car": "car",
    "vehicle.truck": "truck",
    "vehicle.bus.bendy": "bus",
    "vehicle.bus.rigid": "bus",
    "vehicle.trailer": "trailer",
    "vehicle.construction": "construction_vehicle",
    "human.pedestrian.adult": "pedestrian",
    "human.pedestrian.child": "pedestrian",
    "human.pedestrian.construction_worker": "pedestrian",
    "human.pedestrian.police_officer": "pedestrian",
    "vehicle.motorcycle": "motorcycle",
    "vehicle.bicycle": "bicycle",
    "movable_object.trafficcone": "traffic_cone",
    "movable_object.barrier": "barrier",
}
# Argoverse 2 categories (lower case) with a nuScenes detection class; AV2's names that equal
# a class name (bus, truck, pedestrian, bicycle, motorcycle) map through the short names. A
# ridden bicycle or motorcycle is the vehicle's class, as nuScenes labels the pair.
_AV2_NUSCENES = {
    "regular_vehicle": "car",
    "large_vehicle": "truck",
    "box_truck": "truck",
    "truck_cab": "truck",
    "school_bus": "bus",
    "articulated_bus": "bus",
    "vehicular_trailer": "trailer",
    "official_signaler": "pedestrian",
    "bicyclist": "bicycle",
    "motorcyclist": "motorcycle",
    "construction_cone": "traffic_cone",
}
# short names (synthetic, KITTI, gsf's own heads); a KITTI "Cyclist" is a ridden bicycle
_NUSCENES_SHORT = (
    {name: name for name in NUSCENES_CLASS_RANGE} | {"cyclist": "bicycle"} | _AV2_NUSCENES
)

WAYMO_CLASSES = ("vehicle", "pedestrian", "cyclist")
# Waymo's IoU thresholds per class (its detection metrics' standard configuration)
WAYMO_IOU_THRESHOLD = {"vehicle": 0.7, "pedestrian": 0.5, "cyclist": 0.5}
_WAYMO = {
    **{name: "vehicle" for name in ("car", "truck", "bus", "van", "trailer")},
    "construction_vehicle": "vehicle",
    "pedestrian": "pedestrian",
    "cyclist": "cyclist",
    "bicycle": "cyclist",
    **{
        general: "vehicle"
        for general, short in _NUSCENES_GENERAL.items()
        if short in ("car", "truck", "bus", "trailer", "construction_vehicle")
    },
    **{
        general: "pedestrian"
        for general, short in _NUSCENES_GENERAL.items()
        if short == "pedestrian"
    },
    "vehicle.bicycle": "cyclist",
    # Argoverse 2: the vehicles as nuScenes groups them, a ridden bicycle a cyclist
    **{
        name: "vehicle"
        for name, short in _AV2_NUSCENES.items()
        if short in ("car", "truck", "bus", "trailer")
    },
    "official_signaler": "pedestrian",
    "bicyclist": "cyclist",
}


def nuscenes_class(category: str) -> str | None:
    """The nuScenes detection class of a gsf category (any case), None for none."""
    name = category.lower()
    return _NUSCENES_GENERAL.get(name) or _NUSCENES_SHORT.get(name)


def waymo_class(category: str) -> str | None:
    """The Waymo class (vehicle, pedestrian, cyclist) of a gsf category, None for none."""
    return _WAYMO.get(category.lower())


def class_codes(categories: np.ndarray, classes: tuple[str, ...], protocol: str) -> np.ndarray:
    """(N,) int64 index into `classes` of each category's class under `protocol`
    ("nuscenes" or "waymo"); -1 for a category the protocol does not score."""
    mapping = nuscenes_class if protocol == "nuscenes" else waymo_class
    codes, names = pd.factorize(np.asarray(categories, dtype=object))
    mapped = [mapping(str(name)) for name in names]
    lookup = np.array([classes.index(m) if m in classes else -1 for m in mapped] + [-1])
    return np.asarray(lookup[codes], dtype=np.int64)
