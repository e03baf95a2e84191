"""The simulator's gimbal camera: renders what the vehicle's camera sees.

Two renderers draw the same scene (sim.world.build_scene):

- ``fast``: sim.render_fast, an exact projective warp of textured planes
  through the OpenCV lens model (a few ms a frame at 640 x 480);
- ``tiny``: PyBullet's TinyRenderer (CPU, headless) in its own ``p.DIRECT``
  client, so it never touches the physics client. It renders an ideal
  pinhole image large enough to cover the lens's field of view and then
  applies the lens distortion with cv2.remap, the same model as ``fast``.

Both use the camera model of :meth:`SimCamera.camera_model` (K from the
horizontal FOV, distortion from world.yaml), which :meth:`SimCamera.write_camera_yaml`
saves, so ``markercli detect`` works on the frames.

Frames: the vehicle pose is body (FRD) in local NED; the camera is mounted by
vehicle.yaml (R_body_cam, camera_offset_frd_m); images follow OpenCV's pixel
convention (a point cv2.projectPoints maps to (u, v) is drawn at (u, v)).
"""

from __future__ import annotations

import csv
import io
import math
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike

from markercli import frames
from markercli.config import Camera, VehicleConfig, save_camera
from sim.config import WorldConfig
from markercli.errors import InputError, MarkercliError
from sim import render_fast
from sim.render_fast import TexturedPlane
from sim.world import Scene, build_scene

RENDERERS = ("fast", "tiny")
#: what a camera ray that hits nothing sees (BGR), both renderers
SKY_BGR = (235, 206, 160)


def sim_camera_model(world: WorldConfig) -> Camera:
    """The simulated camera: ideal K from the world's FOV and size, plus its distortion."""
    cam = Camera.from_fov(world.camera_width, world.camera_height, world.camera_hfov_deg, name="markercli_sim")
    dist = np.asarray(world.camera_distortion, dtype=float).ravel()
    if dist.size not in (4, 5, 8):
        raise InputError(f"world: camera_distortion needs 4, 5 or 8 OpenCV coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6]]), got {dist.size}")
    return Camera(K=cam.K, dist=dist, width=cam.width, height=cam.height, name=cam.name,
                  distortion_model="rational_polynomial" if dist.size == 8 else "plumb_bob")


def T_body_cam_of(vehicle: VehicleConfig) -> np.ndarray:
    """(4, 4) camera (OpenCV) -> body (FRD) transform of the vehicle's mount."""
    return frames.T_from_R_t(vehicle.R_body_cam_matrix(), vehicle.camera_offset_frd_m)


class FastRenderer:
    """sim.render_fast on a fixed scene, drawing only the planes in view.

    Planes wholly outside the field of view or facing away are dropped before
    rendering (render_fast would otherwise warp a full frame for a plane whose
    far-outside projection it cannot bound).
    """

    name = "fast"
    NEAR_M = 1e-3

    def __init__(self, planes: list[TexturedPlane], camera: Camera) -> None:
        self.planes = planes
        self.camera = camera
        rx, ry = render_fast.pixel_rays(camera)
        # normalised-ray bounds of the image (z = 1), with a pixel of margin
        mx, my = 1.0 / camera.fx, 1.0 / camera.fy
        self._ray_box = (float(rx.min()) - mx, float(rx.max()) + mx, float(ry.min()) - my, float(ry.max()) + my)
        self._bounded = [pl.tile_m is None for pl in planes]
        corners = []
        for pl in planes:
            w2, h2 = pl.size_m[0] / 2.0, pl.size_m[1] / 2.0
            c = np.array([[-w2, -h2, 0.0], [w2, -h2, 0.0], [w2, h2, 0.0], [-w2, h2, 0.0]])
            corners.append(c @ pl.T_world_plane[:3, :3].T + pl.T_world_plane[:3, 3])
        self._corners_ned = np.array(corners)                           # (N, 4, 3)
        self._normals_ned = np.array([pl.T_world_plane[:3, 2] for pl in planes])
        self._origins_ned = np.array([pl.T_world_plane[:3, 3] for pl in planes])

    def visible(self, T_ned_cam: np.ndarray) -> list[TexturedPlane]:
        """The planes that may show in the image from `T_ned_cam` (4, 4; camera -> NED).

        A bounded plane is dropped if it faces away, or if its outline, clipped
        to the half-space in front of the camera, projects wholly outside the
        image's ray bounds (a conservative test: it never drops a visible plane).
        """
        R, t = T_ned_cam[:3, :3], T_ned_cam[:3, 3]
        facing = np.einsum("ij,ij->i", self._normals_ned, t - self._origins_ned) > 0.0
        p_cam = (self._corners_ned - t) @ R                              # (N, 4, 3) in the camera frame
        x0, x1, y0, y1 = self._ray_box
        keep = []
        for i, plane in enumerate(self.planes):
            if not facing[i]:
                continue
            if self._bounded[i]:
                poly = _clip_in_front(p_cam[i], self.NEAR_M)
                if poly is None:
                    continue
                x, y = poly[:, 0] / poly[:, 2], poly[:, 1] / poly[:, 2]
                if x.max() < x0 or x.min() > x1 or y.max() < y0 or y.min() > y1:
                    continue
            keep.append(plane)
        return keep

    def render(self, T_ned_cam: np.ndarray) -> np.ndarray:
        return render_fast.render(self.visible(T_ned_cam), self.camera, T_ned_cam, background_bgr=SKY_BGR)

    def close(self) -> None:
        pass


def _clip_in_front(poly_cam: np.ndarray, near_m: float) -> np.ndarray | None:
    """Clip a planar polygon (n, 3) (camera frame) to z >= near_m; None if nothing is left."""
    z = poly_cam[:, 2]
    inside = z >= near_m
    if inside.all():
        return poly_cam
    if not inside.any():
        return None
    out = []
    n = len(poly_cam)
    for k in range(n):
        a, b = poly_cam[k], poly_cam[(k + 1) % n]
        if inside[k]:
            out.append(a)
        if inside[k] != inside[(k + 1) % n]:
            s = (near_m - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out)


def gl_projection_from_K(K: np.ndarray, width: int, height: int, near_m: float, far_m: float) -> np.ndarray:
    """(4, 4) OpenGL projection matrix (row-major) that images like the pinhole `K`.

    OpenGL eye coordinates (x right, y up, looking along -z) to clip
    coordinates. TinyRenderer samples output pixel (column i, row j from the
    top) at window coordinates (i, H - 1 - j) (measured: pixel corners, not
    centres), so OpenCV pixel (u, v) must land on window (u, H - 1 - v).
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * fx / width
    P[0, 2] = 1.0 - 2.0 * cx / width
    P[1, 1] = 2.0 * fy / height
    P[1, 2] = 2.0 * (cy + 1.0) / height - 1.0
    P[2, 2] = -(far_m + near_m) / (far_m - near_m)
    P[2, 3] = -2.0 * far_m * near_m / (far_m - near_m)
    P[3, 2] = -1.0
    return P


class TinyRenderer:
    """PyBullet's TinyRenderer in its own headless client, plus the lens distortion.

    Every plane becomes a textured two-triangle mesh (the tiled ground a large
    quad whose texture coordinates repeat); textures are PNGs in a private
    temporary folder, deleted by :meth:`close`.
    """

    name = "tiny"
    GROUND_HALF_M = 400.0
    NEAR_M = 0.05
    FAR_M = 1500.0
    MAX_CANVAS_SCALE = 3.0

    def __init__(self, planes: list[TexturedPlane], camera: Camera) -> None:
        import pybullet as p

        self._p = p
        self.camera = camera
        self._tmp = Path(tempfile.mkdtemp(prefix="markercli-tiny-"))
        self._cid = p.connect(p.DIRECT)
        try:
            for i, plane in enumerate(planes):
                self._add_plane(i, plane)
            self._setup_lens()
        except BaseException:
            self.close()
            raise

    # -- scene --------------------------------------------------------------
    def _add_plane(self, index: int, plane: TexturedPlane) -> None:
        p = self._p
        png = self._tmp / f"tex{index:04d}.png"
        if not cv2.imwrite(str(png), plane.texture):
            raise MarkercliError(f"cannot write a texture to {png}")
        tex_id = p.loadTexture(str(png), physicsClientId=self._cid)
        if tex_id < 0:
            raise MarkercliError(f"PyBullet could not load texture {png}")
        if plane.tile_m is not None:
            half_w = half_h = self.GROUND_HALF_M
            reps = math.ceil(self.GROUND_HALF_M / plane.tile_m)
            # texture coordinates stay positive (TinyRenderer wraps with modf)
            # (the texture's centre at the plane origin, as in render_fast)
            u0, u1 = reps + 0.5 - half_w / plane.tile_m, reps + 0.5 + half_w / plane.tile_m
            v0, v1 = u0, u1
        else:
            half_w, half_h = plane.size_m[0] / 2.0, plane.size_m[1] / 2.0
            u0, u1, v0, v1 = 0.0, 1.0, 0.0, 1.0
        # texture v = 1 is the image's top row, plane +y points to it
        corners_plane = np.array([[-half_w, -half_h, 0], [half_w, -half_h, 0], [half_w, half_h, 0], [-half_w, half_h, 0]])
        uvs = [[u0, v0], [u1, v0], [u1, v1], [u0, v1]]
        T = plane.T_world_plane
        corners_enu = frames.enu_from_ned(corners_plane @ T[:3, :3].T + T[:3, 3])
        normal_enu = frames.enu_from_ned(T[:3, 2])
        indices = [0, 1, 2, 0, 2, 3]
        # NED -> ENU is a reflection: keep the triangles counter-clockwise about the normal
        if np.cross(corners_enu[1] - corners_enu[0], corners_enu[2] - corners_enu[0]) @ normal_enu < 0:
            indices = [0, 2, 1, 0, 3, 2]
        vs = p.createVisualShape(p.GEOM_MESH, vertices=corners_enu.tolist(), indices=indices, uvs=uvs,
                                 normals=[normal_enu.tolist()] * 4, physicsClientId=self._cid)
        body = p.createMultiBody(baseMass=0, baseVisualShapeIndex=vs, physicsClientId=self._cid)
        p.changeVisualShape(body, -1, textureUniqueId=tex_id, rgbaColor=[1, 1, 1, 1], physicsClientId=self._cid)

    # -- lens ---------------------------------------------------------------
    def _setup_lens(self) -> None:
        """An ideal canvas camera covering every output pixel's ray, and the remap into the lens."""
        cam = self.camera
        fx, fy = cam.fx, cam.fy
        if not np.any(np.asarray(cam.dist) != 0):
            self._canvas_K, self._canvas_size, self._maps = cam.K.copy(), (cam.width, cam.height), None
            return
        rx, ry = render_fast.pixel_rays(cam)
        ux, uy = fx * rx, fy * ry
        lim_x = self.MAX_CANVAS_SCALE * cam.width / 2.0
        lim_y = self.MAX_CANVAS_SCALE * cam.height / 2.0
        x_lo, x_hi = max(float(ux.min()), -lim_x) - 2, min(float(ux.max()), lim_x) + 2
        y_lo, y_hi = max(float(uy.min()), -lim_y) - 2, min(float(uy.max()), lim_y) + 2
        cxc, cyc = math.ceil(-x_lo), math.ceil(-y_lo)
        wc, hc = int(math.ceil(x_hi + cxc)) + 1, int(math.ceil(y_hi + cyc)) + 1
        self._canvas_K = np.array([[fx, 0.0, cxc], [0.0, fy, cyc], [0.0, 0.0, 1.0]])
        self._canvas_size = (wc, hc)
        self._maps = ((ux + cxc).astype(np.float32), (uy + cyc).astype(np.float32))

    def render_canvas(self, T_ned_cam: np.ndarray) -> np.ndarray:
        """The undistorted pinhole image (canvas K, size) as BGR uint8."""
        p = self._p
        wc, hc = self._canvas_size
        T_enu_gl = frames.T_enu_glcam_from_T_ned_cam(T_ned_cam)
        view = frames.T_inverse(T_enu_gl)
        proj = gl_projection_from_K(self._canvas_K, wc, hc, self.NEAR_M, self.FAR_M)
        _, _, rgba, _, seg = p.getCameraImage(
            wc, hc, viewMatrix=view.T.ravel().tolist(), projectionMatrix=proj.T.ravel().tolist(),
            renderer=p.ER_TINY_RENDERER, shadow=0, lightAmbientCoeff=1.0, lightDiffuseCoeff=0.0,
            lightSpecularCoeff=0.0, physicsClientId=self._cid)
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(hc, wc, 4)
        img = cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR)
        img[np.asarray(seg).reshape(hc, wc) < 0] = SKY_BGR
        return img

    def render(self, T_ned_cam: np.ndarray) -> np.ndarray:
        canvas = self.render_canvas(T_ned_cam)
        if self._maps is None:
            return canvas
        return cv2.remap(canvas, self._maps[0], self._maps[1], cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=SKY_BGR)

    def close(self) -> None:
        if getattr(self, "_cid", None) is not None:
            try:
                self._p.disconnect(physicsClientId=self._cid)
            except self._p.error:
                pass
            self._cid = None
        shutil.rmtree(self._tmp, ignore_errors=True)


class SimCamera:
    """The vehicle's simulated camera.

    world: the WorldConfig (camera size/FOV/distortion, scene, renderer).
    vehicle: the camera mount (default: the thesis's down-looking camera).
    renderer: "fast" or "tiny"; default world.renderer.
    extra_planes: more planes (NED) to draw, e.g. a calibration chessboard.
    """

    def __init__(self, world: WorldConfig, vehicle: VehicleConfig | None = None, renderer: str | None = None,
                 extra_planes: list[TexturedPlane] | None = None) -> None:
        self.world = world
        self.vehicle = vehicle if vehicle is not None else VehicleConfig()
        self.renderer_name = renderer if renderer is not None else world.renderer
        if self.renderer_name not in RENDERERS:
            raise InputError(f"unknown renderer {self.renderer_name!r}: expected one of {', '.join(RENDERERS)}")
        self._camera = sim_camera_model(world)
        self.T_body_cam = T_body_cam_of(self.vehicle)
        self.scene: Scene = build_scene(world)
        planes = self.scene.planes + list(extra_planes or [])
        cls = FastRenderer if self.renderer_name == "fast" else TinyRenderer
        self._renderer = cls(planes, self._camera)

    def camera_model(self) -> Camera:
        """The camera the frames are rendered with (K, distortion, size)."""
        return self._camera

    def T_ned_cam(self, p_ned_body_m: ArrayLike, R_ned_body: ArrayLike) -> np.ndarray:
        """(4, 4) camera (OpenCV) -> NED for a body at `p_ned_body_m` (3,) with attitude `R_ned_body` (3, 3)."""
        return frames.T_from_R_t(R_ned_body, p_ned_body_m) @ self.T_body_cam

    def render(self, p_ned_body_m: ArrayLike, R_ned_body: ArrayLike) -> np.ndarray:
        """The camera image (h, w, 3) uint8 BGR for the body pose (position NED m, rotation FRD -> NED)."""
        return self._renderer.render(self.T_ned_cam(p_ned_body_m, R_ned_body))

    def render_camera(self, T_ned_cam: ArrayLike) -> np.ndarray:
        """The image seen from a camera pose `T_ned_cam` (4, 4; OpenCV camera -> NED)."""
        return self._renderer.render(np.asarray(T_ned_cam, dtype=float))

    def write_camera_yaml(self, path: str | Path) -> Path:
        """Save the calibration matching the rendered frames (ROS camera_info layout)."""
        return save_camera(self._camera, path, header=(
            f"Camera of the markercli simulator: {self._camera.width}x{self._camera.height}, "
            f"{self.world.camera_hfov_deg:g} deg horizontal FOV, {self.renderer_name} renderer.\n"
            "K follows from the FOV (square pixels, centred); the distortion is the one applied to the frames."))

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> SimCamera:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class FrameRecorder:
    """Saves camera frames as numbered PNGs plus ``frames.csv`` (time and pose), in a background thread.

    :meth:`write` only queues the frame (a bounded queue of `queue_frames`): PNG encoding and the disk never
    slow the simulation down; a frame that finds the queue full is dropped and counted (:attr:`dropped`).
    Each PNG is written atomically. frames.csv has one row per saved frame:
    frame, file, time_s, north_m, east_m, down_m (body position, NED) and
    roll_deg, pitch_deg, yaw_deg (body attitude); it is rewritten atomically
    at most every `csv_every_s` seconds of wall time and on :meth:`close`, so
    it always lists frames that exist.

    The folder follows the output rule (:mod:`markercli.outputs`, command ``sim``): files in it that an
    earlier ``markercli sim --record`` did not make (a photo, another program's frame_000001.png) are refused
    unless `force`; this command's own earlier frames are removed first, so the folder holds one recording.
    """

    COLUMNS = ("frame", "file", "time_s", "north_m", "east_m", "down_m", "roll_deg", "pitch_deg", "yaw_deg")
    FILES = ("camera.yaml", "frames.csv")

    def __init__(self, folder: str | Path, csv_every_s: float = 1.0, force: bool = False,
                 queue_frames: int = 64) -> None:
        import queue
        import threading

        from markercli.outputs import Outputs

        self.folder = Path(folder)
        self._guard = Outputs("sim", force=force, batch=True)
        self._prepare_folder()
        self.csv_every_s = csv_every_s
        self._rows: list[tuple] = []
        self._last_csv = -math.inf
        self.count = 0      # frames given to write()
        self.saved = 0      # frames on disk
        self.dropped = 0    # frames the writer could not keep up with
        self._error: BaseException | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=queue_frames)
        self._thread = threading.Thread(target=self._run, name="sim-record", daemon=True)
        self._thread.start()

    def _prepare_folder(self) -> None:
        if self.folder.exists() and not self.folder.is_dir():
            raise InputError(f"--record {self.folder}: exists and is not a folder")
        old_frames = sorted(self.folder.glob("frame_*.png")) if self.folder.is_dir() else []
        for f in (*(self.folder / n for n in self.FILES), *old_frames):
            self._guard.check(f, "--record")  # a file markercli sim did not make: refused unless --force
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"--record {self.folder}: cannot create folder ({exc.strerror})") from exc
        for f in old_frames:  # this command's own earlier recording (or, with --force, replaced files)
            if self._guard.made_here(f):
                f.unlink(missing_ok=True)

    def writing(self, name: str):
        """A temporary path for one more file of the recording (camera.yaml), renamed into place under the
        output rule: ``with recorder.writing("camera.yaml") as tmp: ...``."""
        return self._guard.writing(self.folder / name, "--record")

    def write(self, image: np.ndarray, time_s: float, p_ned_body_m: ArrayLike, R_ned_body: ArrayLike) -> None:
        """Queue one frame (BGR uint8) taken at sim time `time_s` from the given body pose; never blocks."""
        import queue

        if self._error is not None:
            raise self._error
        self.count += 1
        item = (np.array(image, copy=True), float(time_s), np.array(p_ned_body_m, dtype=float).ravel(),
                np.array(R_ned_body, dtype=float))
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            try:
                self._save(*item)
            except BaseException as exc:  # noqa: BLE001 - reported by the next write() or close()
                self._error = exc if isinstance(exc, InputError) else \
                    InputError(f"--record {self.folder}: cannot write frames ({exc})")
                return

    def _save(self, image: np.ndarray, time_s: float, p_ned: np.ndarray, R_ned_body: np.ndarray) -> None:
        self.saved += 1
        name = f"frame_{self.saved:06d}.png"
        path = self.folder / name
        with self._guard.writing(path, "--record") as tmp:
            # fast zlib level: the default (3) costs 2-3 x the time for ~10 % smaller files
            if not cv2.imwrite(str(tmp), image, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
                raise InputError(f"cannot write frame {path}")
        roll, pitch, yaw = frames.attitude_from_R_ned_body(R_ned_body)
        n, e, d = (float(v) for v in p_ned)
        self._rows.append((self.saved, name, f"{time_s:.4f}", f"{n:.4f}", f"{e:.4f}", f"{d:.4f}",
                           f"{math.degrees(roll):.3f}", f"{math.degrees(pitch):.3f}", f"{math.degrees(yaw):.3f}"))
        if time.monotonic() - self._last_csv >= self.csv_every_s:
            self.flush()

    def flush(self) -> None:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.COLUMNS)
        w.writerows(self._rows)
        self._guard.write_text(self.folder / "frames.csv", buf.getvalue(), "--record")
        self._guard.flush()
        self._last_csv = time.monotonic()

    def close(self) -> None:
        """Write what is queued, then frames.csv; raises the writer's error, if it had one."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        if self._error is None:
            self.flush()
        else:
            self._guard.flush()
            raise self._error

    def __enter__(self) -> FrameRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
