"""The heavy work of a run, per message, as pure functions: the main process calls them for
`--jobs 1`, worker processes for more (:mod:`.workers`); either way the bytes written are the
ones these functions return.

- :func:`lidar_frame`: a LiDAR message (PointCloud2, or VelodyneScan packets) -> the cloud -> the
  four virtual scans, serialised for the output (:class:`FrameOut`);
- :func:`fuse_frame`: a frame's scans and its radar scan -> every strategy's three fused scans,
  serialised (:class:`FusedOut`);
- :func:`radar_scan` and :func:`passthrough`: the light work the main process does itself.

A message that cannot be decoded or processed gives a :class:`Bad` (in the result, or raised
by the light ones); any other exception is a bug and propagates.
"""

from __future__ import annotations

import struct
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from scanfusion_cli.config import ExtractParams, FusionParams
from scanfusion_cli.contract import FUSED_KINDS, LIDAR_SCAN_TOPICS
from scanfusion_cli.errors import ScanfusionError
from scanfusion_cli.io.messages import stamp_ns as header_stamp_ns
from scanfusion_cli.types import Scan

if TYPE_CHECKING:
    from scanfusion_cli.extract import VirtualScans

Encode = Callable[[Any, str], bytes]
#: A message as the output stores it, or, when the format cannot hold one of its stamps, what
#: it was made of (a Scan, or the message itself): the writer's own ``write`` then says why.
Encoded = bytes | Scan | Any


class OutputStyle(NamedTuple):
    """How the scans are written: the output format (contract.OUTPUT_FORMATS) and
    pointcloud_to_laserscan's use_inf / inf_epsilon (a beam with no return is +inf, or the
    scan's range_max + inf_epsilon)."""

    kind: str
    use_inf: bool = True
    inf_epsilon: float = 1.0


def styled(scan: Scan, out: OutputStyle) -> Scan:
    """The scan as written: with use_inf false, no return is range_max + inf_epsilon."""
    if out.use_inf:
        return scan
    r = np.array(scan.ranges, dtype=np.float32)
    r[~np.isfinite(r)] = np.float32(float(scan.range_max) + out.inf_epsilon)
    return replace(scan, ranges=r)


def encode_scan(scan: Scan, out: OutputStyle) -> bytes | Scan:
    """A scan as the output stores it (styled), the LaserScan's bytes written directly
    (io.messages.scan_cdr / scan_ros1: what the writer's serialiser gives for scan_to_msg);
    the styled scan itself when a stamp does not fit the format."""
    from scanfusion_cli.io.messages import scan_cdr, scan_ros1

    scan = styled(scan, out)
    try:
        if out.kind != "bag":
            return scan_cdr(scan)
        if not -(2**31) <= scan.stamp_ns // 1_000_000_000 < 2**31:
            return scan  # scan_ros1 would take a uint32 second, the store's serialiser not
        return scan_ros1(scan)
    except (struct.error, OverflowError):
        return scan


class Bad(Exception):
    """One message that cannot be decoded or processed: skipped with keep_going, else it ends
    the run as a partial result. Its text says which message and why."""


def _bad(text: str, cause: BaseException) -> Bad:
    err = Bad(text)
    err.__cause__ = cause
    return err


@dataclass(frozen=True, slots=True)
class FrameOut:
    """One LiDAR message's result.

    bad: why it gave no frame (the other fields are then empty), else None. frame_id: the
    cloud's frame (known as soon as it is decoded, even when extraction then fails). stamp_ns:
    the frame's stamp. scans: the four scans restamped to it (what the fusions take; their
    ``extra`` dropped on the way to another process). encoded: the four LaserScan messages
    (LIDAR_SCAN_TOPICS order) as the output stores them (see :data:`Encoded`). beams, lines:
    per scan, beams with a return and RANSAC lines. warnings: the texts of the warnings the
    extraction gave. seconds: wall time per stage.
    """

    bad: Bad | None
    frame_id: str | None = None
    stamp_ns: int = 0
    scans: VirtualScans | None = None
    encoded: tuple[bytes | Scan, ...] = ()
    points: int = 0
    beams: tuple[int, ...] = ()
    lines: tuple[int, ...] = ()
    warnings: tuple[str, ...] = ()
    seconds: tuple[tuple[str, float], ...] = ()
    #: target_frame: the cloud frame's planar pose in it (x, y m, yaw rad), which the radar
    #: (turned into the cloud's frame) is re-expressed by for the fusion; None: no target_frame
    radar_pose: tuple[float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class FusedOut:
    """One frame's fusions: bad (no fused scan at all), else per (strategy, kind), in the
    order of the strategies and FUSED_KINDS, the message as stored and its beam counts per
    source code (none, LiDAR, radar, fused)."""

    bad: Bad | None
    encoded: tuple[bytes | Scan, ...] = ()
    counts: tuple[tuple[int, int, int, int], ...] = ()
    seconds: tuple[tuple[str, float], ...] = ()


def frame_stamp(msg: Any, log_ns: int) -> int | None:
    """The stamp :func:`lidar_frame` gives the frame (header stamp; the log time for 0), from
    the header alone; None when the header is unreadable (the message is bad then)."""
    try:
        t = header_stamp_ns(msg.header)
    except Exception:  # a damaged bag's definition: lidar_frame says what is wrong
        return None
    return t if t > 0 else log_ns


def lidar_frame(msg: Any, *, log_ns: int, topic: str, packets: bool, lidar_model: str | None,
                params: ExtractParams, out: OutputStyle, transform: Any = None,
                target_frame: str = "") -> FrameOut:
    """Decode one LiDAR message and make its four virtual scans (see :class:`FrameOut`);
    out: how the scans are serialised. transform: a (4, 4) matrix moving the cloud into
    ``target_frame`` before the extraction (pointcloud_to_laserscan's target_frame; the scans
    then carry that frame), or None."""
    from scanfusion_cli.extract import extract_scans
    from scanfusion_cli.extract.scans import ScanWarning
    from scanfusion_cli.io import cloud_from_msg, decode_scan_msg

    t0 = time.perf_counter()
    try:
        cloud = (decode_scan_msg(msg, model=lidar_model, where=topic) if packets
                 else cloud_from_msg(msg))
    except ScanfusionError as err:
        return FrameOut(_bad(f"LiDAR message at t = {log_ns * 1e-9:.3f} s: {err}", err))
    frame_id, radar_pose = cloud.frame_id, None
    origin_z, label = 0.0, None
    if transform is not None:
        origin_z = float(np.asarray(transform)[2, 3])  # the LiDAR's height in target_frame
        label = f"target_frame '{target_frame}'"
        from scanfusion_cli.poses import Transform, transform_cloud

        tr = Transform.from_matrix(transform)
        cloud = transform_cloud(cloud, tr, target_frame)
        pose = tr.planar()
        radar_pose = (pose.x, pose.y, pose.yaw)
    t1 = time.perf_counter()
    stamp = cloud.stamp_ns if cloud.stamp_ns > 0 else log_ns
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ScanWarning)
            vs = extract_scans(cloud, params, origin_z, label)
    except ScanfusionError as err:
        return FrameOut(_bad(f"LiDAR cloud at t = {log_ns * 1e-9:.3f} s: {err}", err),
                        frame_id=frame_id)
    t2 = time.perf_counter()
    scans = []
    beams, lines, encoded = [], [], []
    for key in LIDAR_SCAN_TOPICS:
        sc = getattr(vs, key)
        if sc.stamp_ns != stamp:
            sc = replace(sc, stamp_ns=stamp)
        scans.append(sc)
        beams.append(int(np.isfinite(sc.ranges).sum()))
        ls = sc.extra.get("lines")
        lines.append(len(ls.lines) if ls is not None else 0)
        encoded.append(encode_scan(sc, out))
    t3 = time.perf_counter()
    return FrameOut(
        None, frame_id=frame_id, stamp_ns=stamp,
        scans=vs if all(a is b for a, b in zip(vs, scans, strict=True)) else type(vs)(*scans),
        encoded=tuple(encoded), points=len(cloud), beams=tuple(beams), lines=tuple(lines),
        warnings=tuple(str(w.message) for w in caught),
        seconds=(("decode", t1 - t0), ("extract", t2 - t1), ("write", t3 - t2)),
        radar_pose=radar_pose)


def fuse_frame(scans: VirtualScans, stamp_ns: int, radar: Scan, *,
               algorithms: tuple[str, ...], params: FusionParams, out: OutputStyle,
               radar_pose: tuple[float, float, float] | None = None,
               target_frame: str = "") -> FusedOut:
    """Every strategy's three fused scans of one frame (all or none: a strategy that fails
    leaves the frame without fused scans). radar_pose: with target_frame, the radar (in the
    cloud's frame) is re-expressed in it first (:func:`scanfusion_cli.poses.reexpress_scan`)."""
    from scanfusion_cli.fusion import STRATEGIES
    from scanfusion_cli.pipeline.result import source_counts

    seconds = []
    fused: list[Scan] = []
    t0 = time.perf_counter()
    if radar_pose is not None:
        from scanfusion_cli.poses import Pose2D, reexpress_scan

        radar = reexpress_scan(radar, Pose2D(*radar_pose), target_frame)
    for a in algorithms:
        fn = STRATEGIES[a]
        try:
            fused.extend(fn(getattr(scans, src), radar, params) for src in FUSED_KINDS.values())
        except ScanfusionError as err:
            return FusedOut(_bad(f"fusing the frame at t = {stamp_ns * 1e-9:.3f} s ({a}): "
                                 f"{err}", err))
        t1 = time.perf_counter()
        seconds.append((f"fuse:{a}", t1 - t0))
        t0 = t1
    counts = tuple(source_counts(fs.intensities) for fs in fused)
    encoded = tuple(encode_scan(fs, out) for fs in fused)
    seconds.append(("write", time.perf_counter() - t0))
    return FusedOut(None, encoded, counts, tuple(seconds))


def radar_scan(msg: Any, log_ns: int, params: FusionParams, frame_id: str | None = None,
               mount: tuple[float, float, float] | None = None) -> Scan:
    """A radar LaserScan as /mpr_scan_fixed (stamped with the log time when stamped 0), in
    ``frame_id`` (the LiDAR's: fix_radar turns its bearings into that frame). mount: the
    radar frame's planar pose in the LiDAR's from tf (x, y m, yaw rad): its yaw replaces
    Rotation_calibration (MPR_Version's offset, the unit's own convention, stays) and the
    scan is then moved by its translation; None: MPR_Version + Rotation_calibration alone."""
    import math

    from scanfusion_cli.fusion import fix_radar
    from scanfusion_cli.io import scan_from_msg

    try:
        scan = scan_from_msg(msg)
        if scan.stamp_ns <= 0:
            scan = replace(scan, stamp_ns=log_ns)
        if mount is None:
            return fix_radar(scan, params, frame_id=frame_id)
        x, y, yaw = mount
        fixed = fix_radar(scan, replace(params, Rotation_calibration=math.degrees(yaw)),
                          frame_id=frame_id)
        if abs(x) < 1e-9 and abs(y) < 1e-9:
            return fixed
        from scanfusion_cli.poses import Pose2D, reexpress_scan

        return reexpress_scan(fixed, Pose2D(x, y, 0.0), fixed.frame_id)
    except ScanfusionError as err:
        raise _bad(f"radar message at t = {log_ns * 1e-9:.3f} s: {err}", err) from err


#: Field names of a radar cloud's radial velocity (ti_mmwave_rospkg: velocity; Continental
#: ARS drivers and others: doppler, vr, radial_velocity), tried in this order.
VELOCITY_NAMES = ("velocity", "doppler", "radial_velocity", "vr")
#: and of its echo strength where there is no intensity field (Continental: rcs).
RCS_NAMES = ("rcs", "power", "snr")


def radar_cloud_scan(msg: Any, log_ns: int, params: FusionParams, range_min: float,
                     to_lidar: Any, z_from: Any, frame_id: str | None,
                     ego_velocity: Any = None) -> Scan:
    """A radar PointCloud2 (any field layout with x, y, z) as /mpr_scan_fixed in the LiDAR's
    frame ``frame_id``: its points moved by ``to_lidar`` (a poses.Transform, radar -> LiDAR
    at the cloud's stamp), the height band applied to z in the frame ``z_from`` maps them
    into (target_frame's; None: the LiDAR's), binned by
    :func:`scanfusion_cli.fusion.radarcloud.bin_radar_points`. Stamped with the log time
    when stamped 0. ego_velocity: the radar's own velocity (3,) m/s in its frame, with
    ``params.radar_doppler_gate`` > 0: the points whose radial velocity is further than the
    gate from a static point's, ``-(ego . u)``, are left out (None: all are kept)."""
    from scanfusion_cli.fusion.radarcloud import bin_radar_points
    from scanfusion_cli.io import cloud_from_msg
    from scanfusion_cli.io.messages import cloud_field

    try:
        cloud = cloud_from_msg(msg)
        intensity = cloud.intensity
        if intensity is None:
            intensity = cloud_field(msg, RCS_NAMES)
        velocity = cloud_field(msg, VELOCITY_NAMES)
        stamp = cloud.stamp_ns if cloud.stamp_ns > 0 else log_ns
        pts = cloud.xyz
        if ego_velocity is not None and velocity is not None and params.radar_doppler_gate > 0:
            from scanfusion_cli.fusion.radarcloud import static_doppler

            with np.errstate(invalid="ignore"):
                keep = np.abs(velocity - static_doppler(pts, ego_velocity)) <= \
                    params.radar_doppler_gate
            pts, velocity = pts[keep], velocity[keep]
            intensity = None if intensity is None else np.asarray(intensity)[keep]
        xyz = to_lidar.apply(pts)
        z = xyz[:, 2] if z_from is None else z_from.apply(pts)[:, 2]
        return bin_radar_points(xyz, z, stamp_ns=stamp,
                                frame_id=frame_id or cloud.frame_id, params=params,
                                range_min=range_min, intensity=intensity, velocity=velocity)
    except ScanfusionError as err:
        raise _bad(f"radar cloud at t = {log_ns * 1e-9:.3f} s: {err}", err) from err


def passthrough(topic: str, msgtype: str, msg: Any, log_ns: int, encode: Encode, *,
                raw: bytes | memoryview | None = None, encoding: str | None = None
                ) -> tuple[int, str, Encoded]:
    """(stamp, type, bytes) of a message copied to the output: stamped with its header stamp
    (the log time when it has none or 0); its record ``raw`` as it is where the output's
    encoding is the record's ``encoding`` (a Message's raw and encoding) and the writer's
    definition of the type reads it alike (io.writer.raw_fits); else serialised as it is when
    its fields allow (a message of the bag's own typestore, ROS 1 or 2, with the same fields),
    else converted; the message itself in place of the bytes when the format cannot hold one
    of its stamps."""
    from scanfusion_cli.io.typestore import to_ros2
    from scanfusion_cli.io.writer import WriterError, raw_fits

    where = f"{topic} message at t = {log_ns * 1e-9:.3f} s"
    try:
        hdr = getattr(msg, "header", None)
        stamp = log_ns if hdr is None else header_stamp_ns(hdr)
        stamp = stamp if stamp > 0 else log_ns
    except Exception as err:  # a damaged bag's own definition of the type
        raise _bad(f"{where} has no usable header ({type(err).__name__})", err) from err
    try:
        wtype = msg.__msgtype__
        if raw is not None and raw_fits(encode, msg, wtype, raw, encoding):
            return stamp, wtype, bytes(raw)  # (bytes of bytes: the same object, no copy)
        return stamp, wtype, encode(msg, wtype)
    except WriterError:
        raise
    except (struct.error, OverflowError):  # a stamp the format cannot hold
        return stamp, wtype, msg
    except Exception:  # other fields: convert them
        try:
            msg = to_ros2(msg, msgtype)
        except Exception as err:  # a damaged bag's own definition of the type
            raise _bad(f"{where} cannot be converted ({type(err).__name__})", err) from err
        try:
            return stamp, msg.__msgtype__, encode(msg, msg.__msgtype__)
        except (struct.error, OverflowError):
            return stamp, msg.__msgtype__, msg
