"""Frames of reference of DATASET.md: mount, R_tilt, vehicle <-> rect <-> optical <-> pixel,
and KITTI label boxes <-> vehicle-frame boxes.

Vehicle frame: x forward, y left, z up, origin on the ground below the optical centre.
Rect frame: x right, y down, z forward, origin at the optical centre, level.
Optical frame: the camera's own (OpenCV): x right, y down, z along the optical axis.
Angles are radians inside; degrees only in Mount, as DATASET.md writes them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import AgoppError

# The axis renaming vehicle -> rect: rect x = -vehicle y, rect y = -vehicle z, rect z = vehicle x.
A_RECT_FROM_VEHICLE = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])

# What a camera on a vehicle can be: above the ground and under 10 m (a tall harvester's mast is
# about 4 m), tilted less than straight down or up. A value outside is a typo or a unit slip
# (radians for degrees, millimetres for metres): refused, not silently used.
MOUNT_MAX_HEIGHT_M = 10.0
MOUNT_MAX_ANGLE_DEG = 90.0


@dataclass(frozen=True)
class Mount:
    """The camera on its bracket: height of the optical centre above the ground, and its tilt."""

    height_m: float
    pitch_deg: float = 0.0  # positive looking down
    roll_deg: float = 0.0
    yaw_deg: float = 0.0

    def to_dict(self) -> dict:
        return {"height": self.height_m, "pitch": self.pitch_deg, "roll": self.roll_deg, "yaw": self.yaw_deg}

    @classmethod
    def from_dict(cls, d: dict, where: str = "mount") -> "Mount":
        unknown = set(d) - {"height", "pitch", "roll", "yaw"}
        if unknown:
            raise AgoppError(f"{where}: unknown mount key(s) {sorted(unknown)}; expected height, pitch, roll, yaw")
        if "height" not in d:
            raise AgoppError(f"{where}: the mount needs a height (metres)")
        vals = {}
        for k in ("height", "pitch", "roll", "yaw"):
            v = d.get(k, 0.0)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise AgoppError(f"{where}: mount {k} must be a finite number, got {v!r}")
            vals[k] = float(v)
        if not 0 < vals["height"] <= MOUNT_MAX_HEIGHT_M:
            raise AgoppError(f"{where}: mount height must be > 0 and <= {MOUNT_MAX_HEIGHT_M:g} m, "
                             f"got {vals['height']:g}")
        for k in ("pitch", "roll", "yaw"):
            if abs(vals[k]) > MOUNT_MAX_ANGLE_DEG:
                raise AgoppError(f"{where}: mount {k} must be within +-{MOUNT_MAX_ANGLE_DEG:g} degrees, "
                                 f"got {vals[k]:g}")
        return cls(vals["height"], vals["pitch"], vals["roll"], vals["yaw"])


def parse_mount(text: str) -> Mount:
    """`height=1.2,pitch=18,roll=0,yaw=0`; an angle left out is 0; a key given twice is refused
    (which one was meant?). Errors name the option both agopp-run and agopp-dataset give it as."""
    where = f"--mount {text!r}"
    d = {}
    for part in text.split(","):
        key, sep, raw = part.strip().partition("=")
        key = key.strip()
        if not sep:
            raise AgoppError(f"{where}: expected key=value pairs like height=1.2,pitch=18,roll=0")
        if key in d:
            raise AgoppError(f"{where}: {key} given twice")
        try:
            d[key] = float(raw)
        except ValueError:
            raise AgoppError(f"{where}: {key}={raw!r} is not a number") from None
    return Mount.from_dict(d, where=where)


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def validate(self, where: str = "intrinsics") -> "Intrinsics":
        for k in ("fx", "fy", "cx", "cy"):
            v = getattr(self, k)
            if not math.isfinite(v):
                raise AgoppError(f"{where}: {k} must be finite, got {v}")
        if self.fx <= 0 or self.fy <= 0:
            raise AgoppError(f"{where}: fx and fy must be > 0, got fx={self.fx}, fy={self.fy}")
        return self


# Where the intrinsics state no image size (a calib file's K_depth, an intrinsics.json or CameraInfo
# without width and height) the principal point bounds it: a depth image fits when (cx, cy) lies
# within this fraction of its width (height) of the image's centre ((W - 1)/2, (H - 1)/2). A
# calibrated depth camera puts it within a few per cent; the same camera at another resolution
# (640x400 against 848x480's intrinsics, half or double size) 10-50 % off. A crop of a few per
# cent passes: only a stated size catches every mismatch.
MAX_PRINCIPAL_POINT_OFFSET = 0.1


def depth_size_misfit(intrinsics: Intrinsics, width: int, height: int,
                      stated: tuple[int, int] | None = None, where: str = "its intrinsics") -> str | None:
    """Why a width x height depth image does not fit its intrinsics, or None when it does.

    stated   the (width, height) the intrinsics were given for, when known: the size must equal it;
             else the principal point must lie within MAX_PRINCIPAL_POINT_OFFSET of the centre."""
    if stated is not None:
        if (width, height) != tuple(stated):
            return f"depth is {width}x{height}, {where} says {stated[0]}x{stated[1]}"
        return None
    off_x = abs(intrinsics.cx - (width - 1) / 2.0) / width
    off_y = abs(intrinsics.cy - (height - 1) / 2.0) / height
    if off_x <= MAX_PRINCIPAL_POINT_OFFSET and off_y <= MAX_PRINCIPAL_POINT_OFFSET:
        return None
    implied = f"{round(2 * intrinsics.cx + 1)}x{round(2 * intrinsics.cy + 1)}"
    return (f"depth is {width}x{height}, but the principal point of {where} (cx {intrinsics.cx:g}, "
            f"cy {intrinsics.cy:g}) is that of a {implied} image: it must lie within "
            f"{MAX_PRINCIPAL_POINT_OFFSET:.0%} of the image size of the centre "
            f"({(width - 1) / 2:g}, {(height - 1) / 2:g}); intrinsics for another resolution?")


def parse_intrinsics(text: str) -> Intrinsics:
    """`fx,fy,cx,cy`."""
    parts = text.split(",")
    if len(parts) != 4:
        raise AgoppError(f"intrinsics {text!r}: expected fx,fy,cx,cy")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise AgoppError(f"intrinsics {text!r}: not four numbers") from None
    return Intrinsics(*vals).validate(f"intrinsics {text!r}")


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def R_tilt(mount: Mount) -> np.ndarray:
    """Rz(roll) . Rx(pitch) . Ry(yaw): optical from rect."""
    return _rz(math.radians(mount.roll_deg)) @ _rx(math.radians(mount.pitch_deg)) @ _ry(math.radians(mount.yaw_deg))


def mount_from_R_tilt(R: np.ndarray, height_m: float) -> Mount:
    """Invert R_tilt = Rz(r) Rx(p) Ry(y): row 2 is (-cos p sin y, sin p, cos p cos y)."""
    pitch = math.asin(max(-1.0, min(1.0, R[2, 1])))
    yaw = math.atan2(-R[2, 0], R[2, 2])
    roll = math.atan2(-R[0, 1], R[1, 1])
    return Mount(height_m, math.degrees(pitch), math.degrees(roll), math.degrees(yaw))


def optical_centre_vehicle(mount: Mount) -> np.ndarray:
    """C = (0, 0, h)."""
    return np.array([0.0, 0.0, mount.height_m])


def Tr_velo_to_cam(mount: Mount) -> np.ndarray:
    """[A | -A.C], (3, 4): rect from vehicle."""
    C = optical_centre_vehicle(mount)
    return np.hstack([A_RECT_FROM_VEHICLE, (-A_RECT_FROM_VEHICLE @ C)[:, None]])


def P2(K: np.ndarray, mount: Mount) -> np.ndarray:
    """K . [R_tilt | 0], (3, 4): pixel from rect."""
    return K @ np.hstack([R_tilt(mount), np.zeros((3, 1))])


def rect_from_vehicle(points_vehicle: np.ndarray, mount: Mount) -> np.ndarray:
    """(N, 3) vehicle -> (N, 3) rect."""
    C = optical_centre_vehicle(mount)
    return (np.asarray(points_vehicle, dtype=np.float64)[:, :3] - C) @ A_RECT_FROM_VEHICLE.T


def vehicle_from_rect(points_rect: np.ndarray, mount: Mount) -> np.ndarray:
    C = optical_centre_vehicle(mount)
    return np.asarray(points_rect, dtype=np.float64)[:, :3] @ A_RECT_FROM_VEHICLE + C


def optical_from_rect(points_rect: np.ndarray, mount: Mount) -> np.ndarray:
    return np.asarray(points_rect, dtype=np.float64)[:, :3] @ R_tilt(mount).T


def rect_from_optical(points_optical: np.ndarray, mount: Mount) -> np.ndarray:
    return np.asarray(points_optical, dtype=np.float64)[:, :3] @ R_tilt(mount)


def optical_from_vehicle(points_vehicle: np.ndarray, mount: Mount) -> np.ndarray:
    return optical_from_rect(rect_from_vehicle(points_vehicle, mount), mount)


def vehicle_from_optical(points_optical: np.ndarray, mount: Mount) -> np.ndarray:
    return vehicle_from_rect(rect_from_optical(points_optical, mount), mount)


def pixel_from_optical(points_optical: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) optical -> (N, 2) pixel (u, v) and (N,) depth z. Points with z <= 0 give inf."""
    p = np.asarray(points_optical, dtype=np.float64)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(z > 0, intrinsics.fx * p[:, 0] / z + intrinsics.cx, np.inf)
        v = np.where(z > 0, intrinsics.fy * p[:, 1] / z + intrinsics.cy, np.inf)
    return np.stack([u, v], axis=1), z


def pixel_from_vehicle(points_vehicle: np.ndarray, intrinsics: Intrinsics, mount: Mount) -> tuple[np.ndarray, np.ndarray]:
    return pixel_from_optical(optical_from_vehicle(points_vehicle, mount), intrinsics)


def wrap_angle(a):
    """Wrap to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def vehicle_box_from_label(hwl_xyz_ry: np.ndarray, mount: Mount) -> np.ndarray:
    """KITTI label boxes (N, 7) as (h, w, l, x, y, z, rotation_y) in rect -> vehicle boxes
    (N, 7) as (x, y, z, dx, dy, dz, heading), z at the box centre.

    centre = A^-1 (x, y - h/2, z) + C; (dx, dy, dz) = (l, w, h); heading = -(ry + pi/2).
    """
    b = np.asarray(hwl_xyz_ry, dtype=np.float64).reshape(-1, 7)
    h, w, l = b[:, 0], b[:, 1], b[:, 2]
    centre_rect = np.stack([b[:, 3], b[:, 4] - h / 2, b[:, 5]], axis=1)
    centre = vehicle_from_rect(centre_rect, mount)
    heading = wrap_angle(-(b[:, 6] + np.pi / 2))
    return np.column_stack([centre, l, w, h, heading])


def label_from_vehicle_box(boxes_vehicle: np.ndarray, mount: Mount) -> np.ndarray:
    """Inverse of vehicle_box_from_label: (N, 7) vehicle -> (N, 7) (h, w, l, x, y, z, ry), ry in [-pi, pi)."""
    b = np.asarray(boxes_vehicle, dtype=np.float64).reshape(-1, 7)
    centre_rect = rect_from_vehicle(b[:, :3], mount)
    h = b[:, 5]
    bottom = centre_rect + np.column_stack([np.zeros_like(h), h / 2, np.zeros_like(h)])
    ry = wrap_angle(-b[:, 6] - np.pi / 2)
    return np.column_stack([h, b[:, 4], b[:, 3], bottom, ry])


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """(N, 7) vehicle boxes -> (N, 8, 3) corners: bottom face 0-3 counter-clockwise seen from
    above, starting at (+dx/2, +dy/2), then the top face in the same order."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    sx = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * 0.5
    sy = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * 0.5
    sz = np.array([-1, -1, -1, -1, 1, 1, 1, 1]) * 0.5
    lx = b[:, 3:4] * sx
    ly = b[:, 4:5] * sy
    lz = b[:, 5:6] * sz
    c, s = np.cos(b[:, 6:7]), np.sin(b[:, 6:7])
    x = b[:, 0:1] + c * lx - s * ly
    y = b[:, 1:2] + s * lx + c * ly
    z = b[:, 2:3] + lz
    return np.stack([x, y, z], axis=2)


def points_in_boxes_mask(points: np.ndarray, boxes: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """(N, >=3) points, (M, 7) boxes -> (M, N) bool: the point lies inside or on a face."""
    p = np.asarray(points, dtype=np.float64)[:, :3]
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    out = np.zeros((len(b), len(p)), dtype=bool)
    for i, (x, y, z, dx, dy, dz, th) in enumerate(b):
        c, s = math.cos(th), math.sin(th)
        rx = p[:, 0] - x
        ry = p[:, 1] - y
        lx = c * rx + s * ry
        ly = -s * rx + c * ry
        lz = p[:, 2] - z
        out[i] = (np.abs(lx) <= dx / 2 + eps) & (np.abs(ly) <= dy / 2 + eps) & (np.abs(lz) <= dz / 2 + eps)
    return out
