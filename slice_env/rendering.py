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
import os
import sys

import numpy as np

INSTALL_HINT = (
    "install the Mesa GL libraries (Debian/Ubuntu, as root: "
    "`apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6`) "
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

    Args:
        model: the compiled scene.
        width, height: image size in pixels.
        geomgroups: which geom groups to draw (groups 0-5).
    """

    def __init__(self, model, width: int, height: int, geomgroups: tuple[int, ...]) -> None:
        self._model = model
        self._width, self._height = width, height
        self._geomgroups = geomgroups
        self._renderer = None
        self._option = None

    def _ensure(self):
        if self._renderer is not None:
            return self._renderer
        import mujoco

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

    def rgb(self, data, camera: int) -> np.ndarray:
        """A fresh uint8 (H, W, 3) image."""
        r = self._ensure()
        r.update_scene(data, camera=camera, scene_option=self._option)
        return r.render().copy()

    def segmentation(self, data, camera: int) -> np.ndarray:
        """Geom id per pixel (int32 (H, W)), -1 where no geom is seen."""
        import mujoco

        r = self._ensure()
        r.enable_segmentation_rendering()
        try:
            r.update_scene(data, camera=camera, scene_option=self._option)
            seg = r.render()
        finally:
            r.disable_segmentation_rendering()
        ids = seg[..., 0].copy()
        ids[seg[..., 1] != int(mujoco.mjtObj.mjOBJ_GEOM)] = -1
        return ids

    def depth(self, data, camera: int) -> np.ndarray:
        """Distance from the camera plane in metres (float32 (H, W))."""
        r = self._ensure()
        r.enable_depth_rendering()
        try:
            r.update_scene(data, camera=camera, scene_option=self._option)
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
    flat = labels.ravel()
    xs = np.tile(np.arange(w), h)
    ys = np.repeat(np.arange(h), w)
    x0 = np.full(num_labels, w, dtype=np.int64)
    y0 = np.full(num_labels, h, dtype=np.int64)
    x1 = np.full(num_labels, -1, dtype=np.int64)
    y1 = np.full(num_labels, -1, dtype=np.int64)
    np.minimum.at(x0, flat, xs)
    np.minimum.at(y0, flat, ys)
    np.maximum.at(x1, flat, xs)
    np.maximum.at(y1, flat, ys)
    boxes = np.stack([x0, y0, x1 + 1, y1 + 1], axis=1).astype(np.int32)
    boxes[x1 < 0] = -1
    return boxes
