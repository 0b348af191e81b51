"""Headless offscreen rendering: GL backend choice, lazy renderers, segmentation boxes.

Rendering on a machine without a display goes through EGL (Mesa's software driver works) or
OSMesa. MuJoCo reads ``MUJOCO_GL`` when it is first imported, so ``select_gl_backend`` runs from
``slice_env/__init__.py`` before anything imports mujoco: it keeps a user's choice, else picks
``egl`` when libEGL offers a device, else ``osmesa`` when libOSMesa loads. A renderer is only
created on first use, in the process that uses it: GL contexts cannot be pickled or shared
between processes (Gymnasium #1161, mujoco #991).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import os
import sys
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import mujoco  # at run time imported only once MUJOCO_GL is set (select_gl_backend)

INSTALL_HINT = (
    "install the Mesa GL libraries (Debian/Ubuntu, as root: "
    "`apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 libopengl0`) "
    "or set MUJOCO_GL=egl|osmesa|glfw before importing mujoco"
)


_IMPORTED_TOO_LATE = False  # mujoco was imported before slice_env, with MUJOCO_GL unset


class RenderingUnavailableError(RuntimeError):
    """No OpenGL backend could create a rendering context."""


def _egl_has_device() -> bool:
    try:
        egl = ctypes.CDLL("libEGL.so.1")
    except OSError:
        return False
    get_proc = egl.eglGetProcAddress
    get_proc.restype = ctypes.c_void_p
    get_proc.argtypes = [ctypes.c_char_p]
    address = get_proc(b"eglQueryDevicesEXT")
    if not address:
        return False
    query = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_int))(address)
    count = ctypes.c_int(0)
    return bool(query(0, None, ctypes.byref(count))) and count.value > 0


def _osmesa_loads() -> bool:
    for name in ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"):
        try:
            ctypes.CDLL(name)
            return True
        except OSError:
            continue
    return ctypes.util.find_library("OSMesa") is not None


def select_gl_backend() -> str | None:
    """Sets ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) for headless rendering unless already set.

    Returns:
        The backend in effect, or ``None`` when none was found (rendering will then fail with a
        message naming the packages to install).
    """
    if sys.platform == "linux":
        # llvmpipe's rasteriser threads do not survive fork(): a process that rendered and then
        # forks (AsyncVectorEnv's default start method) hangs its children at their first frame.
        # Rendering in the calling thread is fork-safe and, at these image sizes, measured no
        # slower on 2 cores. Ignored by GPU drivers.
        os.environ.setdefault("LP_NUM_THREADS", "0")
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        if chosen == "osmesa" and "mujoco" not in sys.modules and not _osmesa_loads():
            # PyOpenGL would fail inside `import mujoco` with an AttributeError about glGetError.
            raise RenderingUnavailableError(
                f"MUJOCO_GL=osmesa is set but libOSMesa cannot be loaded. Fix: {INSTALL_HINT}."
            )
        return chosen
    if sys.platform != "linux":
        return None  # macOS/Windows: MuJoCo's own default (cgl/glfw/wgl) is right
    if "mujoco" in sys.modules:
        # Too late to choose: mujoco has already read the (unset) variable.
        global _IMPORTED_TOO_LATE
        _IMPORTED_TOO_LATE = True
        return None
    for backend, available in (("egl", _egl_has_device), ("osmesa", _osmesa_loads)):
        if available():
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
    return None


class SceneRenderer:
    """Renders one camera of the slicing scene: RGB, segmentation and depth, at one size.

    Geoms whose bounding sphere lies wholly outside the camera's view frustum are left out of
    the frame before MuJoCo builds its scene (``visible_geoms``): no pixel changes, since a
    geom outside the frustum draws nothing and nothing else depends on it (no shadows or
    reflections), but software GL (llvmpipe) pays ~20 us for every geom it is handed, and most
    of the arms' links stay out of the side camera's view.

    Args:
        model: the compiled scene.
        width, height: image size in pixels.
        geomgroups: which geom groups to draw (groups 0-5).
        cull: leave out the geoms outside the frustum (``False``: hand MuJoCo every drawn geom,
            the reference the tests compare against).
    """

    # Grows every bounding sphere before the frustum test: a geom is left out only when it
    # is clearly outside, never on the strength of the last bits of a bound.
    CULL_MARGIN_REL = 0.05
    CULL_MARGIN_M = 0.005

    def __init__(
        self, model: mujoco.MjModel, width: int, height: int, geomgroups: tuple[int, ...], cull: bool = True
    ) -> None:
        import mujoco  # lazy: mujoco must load after select_gl_backend sets MUJOCO_GL (slice_env/__init__.py)

        self._model = model
        self._cull = cull
        self._width, self._height = width, height
        self._geomgroups = geomgroups
        self._renderer: mujoco.Renderer | None = None
        self._option: mujoco.MjvOption | None = None
        self._drawn_group = np.array([g in geomgroups for g in range(6)])
        # Planes have no bounding sphere (geom_rbound 0): never left out.
        self._cullable = np.asarray(model.geom_type) != int(mujoco.mjtGeom.mjGEOM_PLANE)

    def _ensure(self) -> mujoco.Renderer:
        if self._renderer is not None:
            return self._renderer
        import mujoco  # lazy: mujoco must load after select_gl_backend sets MUJOCO_GL (slice_env/__init__.py)

        try:
            self._renderer = mujoco.Renderer(self._model, height=self._height, width=self._width)
        except Exception as err:  # backends fail with ImportError, RuntimeError, GLError...
            backend = os.environ.get("MUJOCO_GL", "<unset>")
            hint = INSTALL_HINT
            if _IMPORTED_TOO_LATE:
                hint = (
                    "mujoco was imported before slice_env with MUJOCO_GL unset, so no headless backend "
                    "could be chosen: import slice_env before mujoco (or dm_control), or set MUJOCO_GL=egl"
                )
            raise RenderingUnavailableError(
                f"cannot create an OpenGL context for headless rendering (MUJOCO_GL={backend}): {err}. Fix: {hint}."
            ) from err
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = [1 if g in self._geomgroups else 0 for g in range(6)]
        return self._renderer

    def drawn_geoms(self) -> np.ndarray:
        """Geoms MuJoCo would draw: in a drawn group (clamped to 0-5, as MuJoCo does), alpha above 0."""
        return np.flatnonzero(self._drawn_mask())

    def visible_geoms(self, data: mujoco.MjData, camera: int) -> np.ndarray:
        """The drawn geoms whose bounding sphere meets ``camera``'s view frustum (for ``camera`` >= 0).

        The sphere is centred on the geom's frame (``data.geom_xpos``: the positions the frame
        will show) with radius ``geom_rbound``, grown by ``CULL_MARGIN_REL`` and
        ``CULL_MARGIN_M``; a free camera (-1), or ``cull=False``, keeps every drawn geom.
        """
        drawn = self._drawn_mask()
        drawn[self._outside_frustum(drawn, data, camera)] = False
        return np.flatnonzero(drawn)

    def _drawn_mask(self) -> np.ndarray:
        m = self._model
        # mode="clip": MuJoCo draws a geom of group < 0 or > 5 as one of group 0 or 5.
        return np.take(self._drawn_group, m.geom_group, mode="clip") & (m.geom_rgba[:, 3] > 0)

    def _outside_frustum(self, drawn: np.ndarray, data: mujoco.MjData, camera: int) -> np.ndarray:
        """Indices of the drawn geoms whose bounding sphere lies wholly outside the frustum.

        Whole-model arrays, no per-geom indexing: this runs every frame, and at a few
        microseconds a numpy call, the number of calls is its cost.
        """
        if camera < 0 or not self._cull:
            return np.zeros(0, dtype=np.int64)
        m = self._model
        tan_y = math.tan(0.5 * math.radians(float(m.cam_fovy[camera])))
        tan_x = tan_y * self._width / self._height
        near = float(m.vis.map.znear) * float(m.stat.extent)
        # Camera frame: x right, y up, looking along -z (MuJoCo's convention).
        local = (data.geom_xpos - data.cam_xpos[camera]) @ data.cam_xmat[camera].reshape(3, 3)
        depth = -local[:, 2]
        # geom_rbound bounds a geom about its frame; MuJoCo's collision midphase relies on it too,
        # so whatever resizes a geom at run time keeps it current (SlicePhysics does).
        radius = m.geom_rbound * (1.0 + self.CULL_MARGIN_REL) + self.CULL_MARGIN_M
        # Distance past each side plane (normalised); the sphere is wholly outside when one
        # exceeds its radius. The far plane (50 model extents) is never the one.
        side_x = (np.abs(local[:, 0]) - tan_x * depth) * (1.0 / math.hypot(1.0, tan_x))
        side_y = (np.abs(local[:, 1]) - tan_y * depth) * (1.0 / math.hypot(1.0, tan_y))
        outside = (np.maximum(np.maximum(side_x, side_y), near - depth) > radius) & drawn & self._cullable
        return np.flatnonzero(outside)

    def _update_scene(self, renderer: mujoco.Renderer, data: mujoco.MjData, camera: int) -> None:
        """MuJoCo's scene for this frame, without the geoms outside the frustum.

        They are left out by zeroing their alpha in the model (MuJoCo adds no geom of alpha 0)
        for the time of ``mjv_updateScene`` only; the model's values are put back to the bit.
        """
        m = self._model
        left_out = self._outside_frustum(self._drawn_mask(), data, camera)
        if left_out.size == 0:
            renderer.update_scene(data, camera=camera, scene_option=self._option)
            return
        alpha = m.geom_rgba[left_out, 3].copy()
        m.geom_rgba[left_out, 3] = 0.0
        try:
            renderer.update_scene(data, camera=camera, scene_option=self._option)
        finally:
            m.geom_rgba[left_out, 3] = alpha

    def rgb(self, data: mujoco.MjData, camera: int) -> np.ndarray:
        """A fresh uint8 (H, W, 3) image."""
        r = self._ensure()
        self._update_scene(r, data, camera)
        return r.render().copy()

    def segmentation(self, data: mujoco.MjData, camera: int) -> np.ndarray:
        """Geom id per pixel (int32 (H, W)), -1 where no geom is seen.

        MuJoCo's segmentation render (every geom drawn unlit in a colour that encodes its index
        in the scene plus one, 0 for none), read as an RGB frame and decoded here: the same ids
        as ``mujoco.Renderer``'s segmentation mode for a quarter of its Python cost.
        """
        import mujoco  # lazy: mujoco must load after select_gl_backend sets MUJOCO_GL (slice_env/__init__.py)

        r = self._ensure()
        self._update_scene(r, data, camera)
        scn = r.scene
        flags = scn.flags
        segment, idcolor = int(mujoco.mjtRndFlag.mjRND_SEGMENT), int(mujoco.mjtRndFlag.mjRND_IDCOLOR)
        saved = flags[segment], flags[idcolor]
        flags[segment] = flags[idcolor] = True
        try:
            colours = r.render()
        finally:
            flags[segment], flags[idcolor] = saved
        geom = int(mujoco.mjtObj.mjOBJ_GEOM)
        lookup = np.full(scn.ngeom + 1, -1, dtype=np.int32)
        for g in scn.geoms[: scn.ngeom]:
            if g.segid != -1 and g.objtype == geom:
                lookup[g.segid + 1] = g.objid
        code = colours.astype(np.int32)
        code = code[..., 0] | (code[..., 1] << 8) | (code[..., 2] << 16)
        return lookup[code]

    def depth(self, data: mujoco.MjData, camera: int) -> np.ndarray:
        """Distance from the camera plane in metres (float32 (H, W))."""
        r = self._ensure()
        r.enable_depth_rendering()
        try:
            self._update_scene(r, data, camera)
            depth = r.render()
        finally:
            r.disable_depth_rendering()
        return depth.astype(np.float32)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def label_boxes(labels: np.ndarray, num_labels: int) -> np.ndarray:
    """Tight pixel boxes of each label in a label image.

    Args:
        labels: int (H, W) image, values in ``[0, num_labels)``; 0 is background.
        num_labels: number of label values.

    Returns:
        int32 ``(num_labels, 4)`` boxes ``(x0, y0, x1, y1)`` with exclusive ``x1, y1``; rows of
        ``-1`` for labels that cover no pixel.
    """
    h, w = labels.shape
    # Which labels occur in each row and in each column, then the first and last of each.
    lab = labels.astype(np.intp)
    rows = np.bincount((lab * h + np.arange(h)[:, None]).ravel(), minlength=num_labels * h).reshape(num_labels, h) > 0
    cols = np.bincount((lab * w + np.arange(w)).ravel(), minlength=num_labels * w).reshape(num_labels, w) > 0
    y0 = rows.argmax(axis=1)
    y1 = h - rows[:, ::-1].argmax(axis=1)
    x0 = cols.argmax(axis=1)
    x1 = w - cols[:, ::-1].argmax(axis=1)
    boxes = np.stack([x0, y0, x1, y1], axis=1).astype(np.int32)
    boxes[~rows.any(axis=1)] = -1
    return boxes
