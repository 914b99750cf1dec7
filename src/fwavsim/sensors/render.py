"""Headless offscreen rendering of a MuJoCo model: RGB and metric depth from one pass,
segmentation (geom ids) from a second; either of the whole image or of a range of its
rows (rolling-shutter bands).

The GL backend is chosen here, not by ``mujoco.Renderer``'s import-time ``MUJOCO_GL``:
``backend="auto"`` takes EGL if its library is installed (the GPU where there is one,
Mesa llvmpipe on a CPU machine), else OSMesa; ``"egl"`` or ``"osmesa"`` forces one; the
``FWAVSIM_GL`` environment variable overrides ``auto``. One backend per process
(PyOpenGL binds its platform once). Written instead of using ``mujoco.Renderer``
because that one picks its backend when ``mujoco`` is first imported and reads RGB and
depth in separate renders.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numba import njit

from fwavsim._gl import default_backend

_CONTEXTS: dict[str, type] = {}


def _context_class(name: str):
    if name == "egl":
        from mujoco.egl import GLContext
    elif name == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        raise ValueError(f"unknown GL backend {name!r}; allowed: auto, egl, osmesa")
    return GLContext


def choose_backend(backend: str = "auto") -> str:
    """The backend to use: ``backend`` if given, else the process's
    (:func:`fwavsim._gl.default_backend`: ``FWAVSIM_GL``, ``MUJOCO_GL``, EGL if installed,
    OSMesa). PyOpenGL binds one platform per process: set ``FWAVSIM_GL`` before the first
    import of fwavsim or mujoco to change it."""
    if backend != "auto":
        return backend
    name = default_backend()
    if name is None:
        raise RuntimeError(
            "no offscreen GL library (EGL or OSMesa) is installed; make system-deps installs them"
        )
    return name


def make_gl_context(width: int, height: int, backend: str = "auto"):
    """An offscreen GL context (made current) and the backend's name."""
    name = choose_backend(backend)
    try:
        ctx = _context_class(name)(width, height)
    except Exception as exc:
        raise RuntimeError(
            f"offscreen GL backend {name!r} failed: {exc} (another backend: "
            "set FWAVSIM_GL=egl or osmesa before the first render)"
        ) from exc
    ctx.make_current()
    return ctx, name


class OffscreenRenderer:
    """Renders ``model`` at ``width`` x ``height`` from a named or free camera.

    ``shadows``, ``reflections`` (off by default: on llvmpipe they dominate the cost) and
    the model's ``vis.quality.offsamples`` (MSAA) set the cost.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int,
        height: int,
        *,
        backend: str = "auto",
        shadows: bool = False,
        reflections: bool = False,
    ):
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(
                f"image {width} x {height} exceeds the model's offscreen buffer "
                f"{model.vis.global_.offwidth} x {model.vis.global_.offheight}"
            )
        self.model, self.width, self.height = model, width, height
        self.ctx, self.backend = make_gl_context(width, height, backend)
        self.scene = mujoco.MjvScene(model, maxgeom=10000)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = reflections
        self.option = mujoco.MjvOption()
        self.mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self.mjr)
        self.mjr.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self.rect = mujoco.MjrRect(0, 0, width, height)
        self.camera = mujoco.MjvCamera()
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._depth = np.empty((height, width), np.float32)

    def _update(self, data: mujoco.MjData, camera) -> None:
        if isinstance(camera, mujoco.MjvCamera):
            cam = camera
        else:
            cam = self.camera
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            cam.fixedcamid = camera
        mujoco.mjv_updateScene(
            self.model, data, self.option, None, cam, mujoco.mjtCatBit.mjCAT_ALL.value, self.scene
        )

    def render(self, data: mujoco.MjData, camera, depth: bool = False, rows: slice | None = None):
        """RGB (h, w, 3) uint8 and, with ``depth``, metric depth along the optical axis
        (h, w) float32 [m] from the same render, top row first. ``rows``: only the image
        rows ``[start, stop)`` (top row 0), rendered through that slice of the frustum: the
        same pixels as the whole frame's rows, at a share of the cost (rolling-shutter
        bands)."""
        self.ctx.make_current()
        self._update(data, camera)
        rect = self._rows_rect(rows)
        rgb, z = self._rgb[: rect.height], self._depth[: rect.height]
        mujoco.mjr_render(rect, self.scene, self.mjr)
        mujoco.mjr_readPixels(rgb, z if depth else None, rect, self.mjr)
        if not depth:
            return np.flipud(rgb).copy(), None
        return np.flipud(rgb).copy(), np.flipud(self._metric(z)).copy()

    def _rows_rect(self, rows: slice | None) -> mujoco.MjrRect:
        """The viewport of image rows ``rows`` (None: all), the updated scene's frustum
        narrowed to them."""
        if rows is None or rows.indices(self.height)[:2] == (0, self.height):
            return self.rect
        return self._crop(rows)

    def _crop(self, rows: slice) -> mujoco.MjrRect:
        """Narrow the updated scene's frustum to image rows ``rows``; their viewport."""
        start, stop = rows.indices(self.height)[:2]
        if stop <= start:
            raise ValueError(f"rows {rows} select no row of a {self.height}-row image")
        for cam in self.scene.camera:
            top, bottom = cam.frustum_top, cam.frustum_bottom
            if cam.frustum_width == 0:  # MuJoCo's default: the half-width from the aspect
                cam.frustum_width = (top - bottom) / 2 * self.width / self.height
            cam.frustum_top = top - (top - bottom) * start / self.height
            cam.frustum_bottom = top - (top - bottom) * stop / self.height
        return mujoco.MjrRect(0, 0, self.width, stop - start)

    def _metric(self, z: np.ndarray) -> np.ndarray:
        """Depth buffer (reversed Z) to metric depth [m], as MuJoCo's own renderer."""
        extent = self.model.stat.extent
        near = np.float32(self.model.vis.map.znear * extent)
        far = np.float32(self.model.vis.map.zfar * extent)
        c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
        d = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
        return (d / (z.astype(np.float64) + c)).astype(np.float32)

    def segmentation(self, data: mujoco.MjData, camera, rows: slice | None = None) -> np.ndarray:
        """Geom id of every pixel (h, w) int32, -1 where no geom is seen. ``rows``: only
        the image rows ``[start, stop)``, through that slice of the frustum (as
        :meth:`render`)."""
        self.ctx.make_current()
        self._update(data, camera)
        rect = self._rows_rect(rows)
        ids = self._rgb[: rect.height]
        flags = self.scene.flags
        saved = flags.copy()
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        try:
            mujoco.mjr_render(rect, self.scene, self.mjr)
            mujoco.mjr_readPixels(ids, None, rect, self.mjr)
        finally:
            np.copyto(flags, saved)
        lut = np.full(self.scene.ngeom + 1, -1, dtype=np.int32)
        for g in self.scene.geoms[: self.scene.ngeom]:
            if g.segid != -1 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                lut[g.segid + 1] = g.objid
        out = np.empty((rect.height, self.width), np.int32)
        _segment_ids(ids, lut, out)
        return out

    def close(self) -> None:
        """Free the GL resources with this renderer's own context current: freed under
        another context, the MjrContext would delete that context's framebuffers (GL
        object ids repeat across contexts)."""
        ctx = getattr(self, "ctx", None)
        if ctx is None:
            return
        ctx.make_current()
        self.mjr.free()
        ctx.free()
        self.ctx = None

    def __del__(self) -> None:
        # Not contextlib.suppress: at interpreter exit the module's globals (contextlib
        # among them) may already be None, and the GL library gone.
        try:  # noqa: SIM105
            self.close()
        except Exception:
            pass


@njit(cache=True)
def _segment_ids(rgb, lut, out):
    """Geom ids (``lut`` of the colour-coded segment id, 0 = none; ids beyond the table
    clipped to its end) of a segmentation render read bottom row first, top row first."""
    h = rgb.shape[0]
    top = lut.size - 1
    for i in range(h):
        for j in range(rgb.shape[1]):
            p = rgb[h - 1 - i, j]
            segid = np.int64(p[0]) + (np.int64(p[1]) << 8) + (np.int64(p[2]) << 16)
            out[i, j] = lut[min(segid, top)]
