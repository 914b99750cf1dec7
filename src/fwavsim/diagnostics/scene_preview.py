"""Scene pictures and export (``fwavsim scene preview | export``): the episode's scene
rendered offscreen (MuJoCo, EGL) from above (orthographic, as a map: axes in metres and a
scale bar), in perspective and by semantic class, and the whole model as MJCF."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt
import mujoco
import numpy as np
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar
from PIL import Image

from fwavsim.config.schema import EpisodeConfig
from fwavsim.pipeline import build_episode
from fwavsim.world.semantics import CLASSES


def _camera(lookat, distance, azimuth, elevation, orthographic=False) -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    cam.lookat[:] = lookat
    cam.distance, cam.azimuth, cam.elevation = distance, azimuth, elevation
    cam.orthographic = int(orthographic)  # then vis.global_.fovy is the height [m]
    return cam


def scale_bar_length(width_m: float) -> float:
    """A round length (1, 2 or 5 x 10^k m) of about a fifth of ``width_m``: the top view's
    scale bar."""
    target = width_m / 5.0
    power = 10.0 ** math.floor(math.log10(target))
    return max(m * power for m in (1.0, 2.0, 5.0) if m * power <= target)


def draw_top_view(ax, image: np.ndarray, centre, height_m: float) -> float:
    """Show the orthographic top view ``image`` (its rows span ``height_m`` metres along
    world y, centred on ``centre``) as a map: world x right, y up, axes in metres, and a
    scale bar. Returns the bar's length [m]."""
    h_px, w_px = image.shape[:2]
    width_m = height_m * w_px / h_px
    cx, cy = float(centre[0]), float(centre[1])
    ax.imshow(
        image, extent=(cx - width_m / 2, cx + width_m / 2, cy - height_m / 2, cy + height_m / 2)
    )
    ax.set(xlabel="x [m]", ylabel="y [m]")
    bar = scale_bar_length(width_m)
    label = f"{bar:g} m"
    ax.add_artist(
        AnchoredSizeBar(
            ax.transData,
            bar,
            label,
            "lower left",
            pad=0.4,
            color="black",
            frameon=True,
            size_vertical=height_m / 150,
            label_top=True,
        )
    )
    return bar


def preview_scene(cfg: EpisodeConfig, out: Path, *, episode: int = 0, width: int = 640) -> Path:
    """Write a PNG of episode ``episode``'s scene: top view, perspective view, semantic
    classes (perspective); the vehicle at its spawn point. Returns the path."""
    setup = build_episode(cfg, episode)
    model, data = setup.sim.model, setup.sim.data
    scene = setup.sim.vehicle.scene
    if scene is not None:
        scene.move(data, 0.0)
    mujoco.mj_forward(model, data)
    lo, hi = (
        scene.scene.bounds
        if scene is not None
        else (np.array([-3.0, -3.0, 0.0]), np.array([3.0, 3.0, 2.0]))
    )
    centre = (np.asarray(lo) + np.asarray(hi)) / 2
    extent = float(np.max(np.asarray(hi) - np.asarray(lo)))
    height = width * 3 // 4
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    top_height_m = 1.1 * extent  # the top view's vertical extent (orthographic)
    views = {
        "top": _camera(centre, 1.1 * extent, 90.0, -90.0, orthographic=True),  # up: +y
        "perspective": _camera(centre, 0.9 * extent, 135.0, -35.0),
    }
    images = {}
    with mujoco.Renderer(model, height, width) as renderer:
        # Shadows and reflections dominate software rendering cost; a preview needs neither.
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        opt = mujoco.MjvOption()
        opt.geomgroup[:] = 1
        ceiling = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "obj/ceiling/0")
        if ceiling >= 0:  # look into the room through its ceiling
            model.geom_rgba[ceiling, 3] = 0.0
        vis = model.vis.global_
        fovy_deg = vis.fovy
        for name, cam in views.items():
            vis.fovy = top_height_m if cam.orthographic else fovy_deg
            renderer.update_scene(data, camera=cam, scene_option=opt)
            images[name] = renderer.render().copy()
        vis.fovy = fovy_deg
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera=views["perspective"], scene_option=opt)
        seg = renderer.render()
    colours = np.array([c.rgb for c in CLASSES])
    klass = np.zeros(seg.shape[:2], dtype=int)
    geom = seg[..., 0]
    is_geom = (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & (geom >= 0)
    if scene is not None:
        klass[is_geom] = scene.geom_class[geom[is_geom]]
    semantic = colours[klass]
    semantic[~is_geom] = 1.0
    fig, axes = plt.subplots(1, 3, figsize=(18, 5.2), layout="constrained")
    draw_top_view(axes[0], images["top"], centre, top_height_m)
    axes[0].set_title("top (orthographic)")
    for ax, (title, img) in zip(
        axes[1:], (("perspective", images["perspective"]), ("semantic classes", semantic))
    ):
        ax.imshow(img)
        ax.set_title(title)
        ax.axis("off")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c.rgb) for c in CLASSES]
    axes[2].legend(handles, [c.name for c in CLASSES], loc="lower right", fontsize=8)
    n = 0 if scene is None else len(scene.scene.objects)
    fig.suptitle(f"{cfg.name}: {cfg.scene.type} scene, {n} objects, episode {episode}")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def export_scene(cfg: EpisodeConfig, out: Path, *, episode: int = 0) -> Path:
    """Write episode ``episode``'s whole model (vehicle and scene) as MJCF; the
    appearance's textures (image buffers in the spec, which MJCF cannot hold) as PNG files
    in ``<out stem>_textures/`` beside it, referenced by relative path."""
    spec = build_episode(cfg, episode).sim.vehicle.spec
    out.parent.mkdir(parents=True, exist_ok=True)
    textures = [t for t in spec.textures if len(t.data)]
    folder = out.parent / f"{out.stem}_textures"
    if textures:
        folder.mkdir(exist_ok=True)
        spec.modelfiledir = str(out.parent.resolve())  # to_xml compiles: files from there
    for k, t in enumerate(textures):
        name, kind = t.name, t.type
        image = np.frombuffer(bytes(t.data), np.uint8).reshape(t.height, t.width, t.nchannel)
        file = folder / f"{k:03d}.png"
        Image.fromarray(image).save(file)
        spec.delete(t)
        spec.add_texture(
            name=name,
            type=kind,
            colorspace=mujoco.mjtColorSpace.mjCOLORSPACE_LINEAR,
            file=str(file.relative_to(out.parent)),
        )
    out.write_text(spec.to_xml())
    return out
