"""Synthetic glove-labelling scenes: presets, static layout and per-frame scenes.

A scene is a person facing the camera and wearing two gloves of different colours: both
hands with skin forearms and shirt sleeves going back to the shoulders, a face and a torso
behind them, a table and a wall, and clutter, some of it close in hue to a glove but
different in saturation or value (the HSV method of §3.2 must separate it). Over a
recording the light and the glove hue drift, the hands move (``synth.motion``) and the
sensor adds structured-light depth effects and colour artefacts (``synth.sensor``).

Ground truth (``SynthFrame.labels``) is the CLEAN render's labels on the depth pixel grid,
kept only where the sensor's depth is valid in R_D = [0.15, 1.5] m.
"""

from __future__ import annotations

import colorsys
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from glovelabel.camera import DEPTH_MAX_M, DEPTH_MIN_M, Intrinsics
from glovelabel.synth.hand import HandShape
from glovelabel.synth.motion import MotionConfig, catmull_rom, two_hand_motion
from glovelabel.synth.primitives import MATTE, PLASTIC, SKIN, Box, Capsule, Ellipsoid, Material, Plane
from glovelabel.synth.primitives import RoundedCone, Sphere, euler_rotation
from glovelabel.synth.render import HandInstance, Light, Scene, render
from glovelabel.synth.sensor import SensorModel, apply_color_effects, apply_depth_effects
from glovelabel.synth.stress import Lookalike, StressConfig, gain_track, make_lookalike, near_hue

#: Recording resolution and intrinsics of ``glovelabel synth`` (pixels at 640x480).
DEFAULT_INTRINSICS = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
FPS = 30

# Random-stream ids: each part of the scene draws from its own stream, so changing e.g. the
# number of clutter objects does not change the motion of the same seed.
_S_LAYOUT, _S_MOTION, _S_DRIFT, _S_FRAME, _S_STRESS = 1, 2, 3, 4, 5


def hsv_to_rgb(hsv_cv: tuple[float, float, float]) -> tuple[float, float, float]:
    """OpenCV HSV (H 0-180, S 0-255, V 0-255) to RGB floats 0-255."""
    h, s, v = hsv_cv
    r, g, b = colorsys.hsv_to_rgb((h % 180.0) / 180.0, s / 255.0, v / 255.0)
    return (255.0 * r, 255.0 * g, 255.0 * b)


def rgb_to_hsv(rgb: tuple[float, float, float]) -> tuple[float, float, float]:
    """RGB 0-255 to OpenCV HSV (H 0-180, S 0-255, V 0-255)."""
    h, s, v = colorsys.rgb_to_hsv(*(c / 255.0 for c in rgb))
    return (180.0 * h, 255.0 * s, 255.0 * v)


@dataclass(frozen=True)
class ScenePreset:
    """Everything that distinguishes ``easy`` from ``hard``. Colours are OpenCV HSV."""

    name: str
    glove_left_hsv: tuple[float, float, float] = (60.0, 200.0, 200.0)    # green
    glove_right_hsv: tuple[float, float, float] = (150.0, 190.0, 210.0)  # magenta
    n_clutter: int = 4                  # random-colour objects
    n_close_hue: int = 1                # per glove: same hue (+-8 H units), very different S or V
    n_nasty: int = 0                    # per glove: hue within +-3 H units, S/V only ~25 % off, in range
    hue_drift_deg: float = 2.0          # glove hue drift amplitude, degrees of the 360 deg circle
    light_intensity_drift: float = 0.1  # relative amplitude of the light intensity changes
    light_direction_drift_deg: float = 10.0
    exposure_drift: float = 0.03        # relative colour gain drift (auto exposure)
    white_balance_drift: float = 0.01   # relative per-channel gain drift
    drift_interval_s: float = 2.0
    baseline_m: float = 0.05            # projector-camera baseline of the depth sensor
    body_depth_m: tuple[float, float] = (0.95, 1.15)
    wall_depth_m: tuple[float, float] = (1.6, 2.2)
    motion: MotionConfig = field(default_factory=MotionConfig)
    sensor: SensorModel = field(default_factory=SensorModel)
    stress: StressConfig = field(default_factory=StressConfig)  #: off in easy and hard (synth.stress)

    def to_dict(self) -> dict:
        return asdict(self)


PRESETS: dict[str, ScenePreset] = {
    "easy": ScenePreset(name="easy"),
    "hard": ScenePreset(
        name="hard",
        n_clutter=8, n_close_hue=2, n_nasty=1,
        hue_drift_deg=6.0, light_intensity_drift=0.35, light_direction_drift_deg=35.0,
        exposure_drift=0.12, white_balance_drift=0.05, drift_interval_s=1.2,
        body_depth_m=(0.85, 1.05), wall_depth_m=(1.3, 1.9),
        motion=MotionConfig(key_interval_s=0.7, pose_jitter_deg=12.0, rotation_sd_deg=(30.0, 40.0, 35.0),
                            back_p=0.3, overlap_p=0.3, leave_p=0.1, tremor_m=0.003),
        sensor=SensorModel(disparity_step_px=1.0 / 8.0, disparity_noise_px=0.06, edge_dropout_p=0.8,
                           speckle_holes=12, speckle_radius_px=4.0, misregistration_px=(2.0, 1.0),
                           color_noise_sigma=4.0, jpeg_quality=70),
    ),
}

#: The stress scenes (glovelabel.synth.stress): the easy scene plus one condition each, so each
#: condition's effect on the labelling is measured alone; the seed draws the condition's free values.
_STRESS = {
    "exposure-up": StressConfig(exposure_ramp=0.25),
    "exposure-down": StressConfig(exposure_ramp=-0.25),
    "flicker": StressConfig(flicker_amp=0.12),
    "lookalike-static": StressConfig(lookalike="static"),
    "lookalike-moving": StressConfig(lookalike="moving"),
    "skin-glove": StressConfig(glove_near_skin=14.0),
    "sleeves": StressConfig(sleeve_hue_offset=14.0),
}
STRESS_SCENES = tuple(_STRESS)
PRESETS.update({name: replace(PRESETS["easy"], name=name, stress=cfg) for name, cfg in _STRESS.items()})


def get_preset(name: str) -> ScenePreset:
    """The preset called ``name``; ValueError listing the known ones otherwise."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown scene {name!r} (known: {', '.join(PRESETS)})") from None


@dataclass(frozen=True, eq=False)
class SynthFrame:
    """One frame as the sensor delivers it, plus its ground truth.

    ``color`` uint8 HxWx3 RGB (misregistered by the sensor model), ``depth`` float32 HxW metres
    (NaN invalid), ``labels`` uint8 HxW ground truth on the depth grid, ``clean_labels`` the
    render's labels before the validity mask, ``joints`` side -> (21,3) metres camera space,
    ``visible`` side -> bool (has labelled pixels), ``glove_hsv`` side -> OpenCV HSV albedo,
    ``light`` (4,) intensity and direction, ``timestamp`` seconds.
    """

    index: int
    timestamp: float
    color: np.ndarray
    depth: np.ndarray
    labels: np.ndarray
    clean_labels: np.ndarray
    joints: dict
    visible: dict
    glove_hsv: dict
    light: np.ndarray


def _skin(rng: np.random.Generator) -> tuple[float, float, float]:
    # Skin tones: hue 5-14 (OpenCV units, orange), moderate saturation, wide value range.
    return hsv_to_rgb((rng.uniform(5, 14), rng.uniform(70, 140), rng.uniform(120, 235)))


def _far_hue(rng: np.random.Generator, avoid: list[float], margin: float = 20.0) -> float:
    """A hue (0-180) at least ``margin`` H units from every hue in ``avoid`` (circular)."""
    for _ in range(100):
        h = rng.uniform(0, 180)
        if all(min(abs(h - a) % 180, 180 - abs(h - a) % 180) >= margin for a in avoid):
            return h
    return (avoid[0] + 90.0) % 180.0


@dataclass(frozen=True)
class Layout:
    """The static part of a recording: primitives that never move, person, skin and shirt."""

    static: tuple
    shoulders: dict           # side -> (3,) metres
    skin_rgb: tuple
    shirt_rgb: tuple
    shapes: dict              # side -> HandShape (one person: the right is the left's twin)
    clutter_kinds: tuple      # per clutter object: "random", "close_hue" or "nasty"
    body_z: float             # depth of the torso centre, metres
    glove_hsv: dict = field(default_factory=dict)  # side -> OpenCV HSV of the glove (before the drift)
    sleeve_rgb: tuple | None = None  # the sleeves' colour (None: the shirt's)
    lookalike: Lookalike | None = None  # synth.stress's look-alike object


def make_layout(rng: np.random.Generator, preset: ScenePreset, srng: np.random.Generator | None = None) -> Layout:
    """Sample wall, table, person (face, torso) and clutter for one recording; ``srng`` draws
    the stress conditions' values (``preset.stress``; its own stream: ``rng`` draws the same)."""
    gl, gr = preset.glove_left_hsv, preset.glove_right_hsv
    skin = _skin(rng)
    st, srng = preset.stress, srng if srng is not None else np.random.default_rng(0)
    if st.glove_near_skin > 0:
        # an orange / tan glove: hue next to the skin's, more saturated than skin
        sh = rgb_to_hsv(skin)[0]
        gl = (near_hue(srng, sh, (0.5 * st.glove_near_skin, st.glove_near_skin)), srng.uniform(170, 220),
              srng.uniform(170, 220))
    shirt = hsv_to_rgb((_far_hue(rng, [gl[0], gr[0]], 25.0), rng.uniform(20, 160), rng.uniform(60, 200)))
    zb = rng.uniform(*preset.body_depth_m)
    xb = rng.normal(0.0, 0.04)
    zw = rng.uniform(*preset.wall_depth_m)
    wall_rgb = hsv_to_rgb((rng.uniform(0, 180), rng.uniform(5, 40), rng.uniform(140, 230)))
    table_rgb = hsv_to_rgb((rng.uniform(8, 25), rng.uniform(40, 140), rng.uniform(80, 180)))
    table_y = rng.uniform(0.3, 0.42)
    prims: list = [
        Plane(point=(0.0, 0.0, zw), normal=euler_rotation(rng.normal(0, 4), rng.normal(0, 12), 0) @ [0, 0, -1.0],
              color=wall_rgb, material=MATTE),
        Plane(point=(0.0, table_y, 0.0), normal=(0.0, -1.0, 0.0), color=table_rgb, material=MATTE),
        Ellipsoid(center=(xb, 0.2, zb), radii=(0.21, 0.32, 0.12), color=shirt, material=MATTE),   # torso
        Capsule(a=(xb, -0.08, zb), b=(xb, -0.16, zb), radius=0.05, color=skin, material=SKIN),    # neck
        Ellipsoid(center=(xb, -0.27, zb - 0.02), radii=(0.08, 0.11, 0.09), color=skin, material=SKIN),  # face
        Sphere(center=(xb, -0.31, zb + 0.02), radius=0.09,
               color=hsv_to_rgb((rng.uniform(5, 20), rng.uniform(60, 200), rng.uniform(20, 90))),
               material=MATTE),  # hair, behind the face
    ]
    kinds: list[str] = []
    for _ in range(preset.n_clutter):
        prims.append(_clutter(rng, hsv_to_rgb((rng.uniform(0, 180), rng.uniform(30, 255), rng.uniform(40, 255))),
                              table_y, zw, near=False))
        kinds.append("random")
    for g in (gl, gr):
        for _ in range(preset.n_close_hue):
            # Same hue, but either washed out (low S) or dark (low V): separable in HSV.
            if rng.random() < 0.5:
                hsv = (g[0] + rng.uniform(-8, 8), g[1] * rng.uniform(0.15, 0.35), min(255.0, g[2] * rng.uniform(0.9, 1.2)))
            else:
                hsv = (g[0] + rng.uniform(-8, 8), g[1] * rng.uniform(0.8, 1.0), g[2] * rng.uniform(0.15, 0.3))
            prims.append(_clutter(rng, hsv_to_rgb(hsv), table_y, zw, near=False))
            kinds.append("close_hue")
        for _ in range(preset.n_nasty):
            # Nearly the glove's hue, S and V only ~25 % off, and inside R_D: only the largest
            # connected component and a tight HSV range keep it out of the glove mask.
            hsv = (g[0] + rng.uniform(-3, 3), g[1] * rng.uniform(0.7, 0.8), min(255.0, g[2] * rng.uniform(0.7, 1.25)))
            prims.append(_clutter(rng, hsv_to_rgb(hsv), table_y, zw, near=True))
            kinds.append("nasty")
    sx = 0.19
    shoulders = {"left": np.array([xb + sx, -0.05, zb]), "right": np.array([xb - sx, -0.05, zb])}
    shape = HandShape.sample(rng)
    gloves = {"left": tuple(gl), "right": tuple(gr)}
    sleeve = None
    if st.sleeve_hue_offset > 0:
        g = gloves[str(srng.choice(("left", "right")))]
        sleeve = hsv_to_rgb((near_hue(srng, g[0], (0.6 * st.sleeve_hue_offset, st.sleeve_hue_offset)),
                             g[1] * srng.uniform(0.6, 0.95), g[2] * srng.uniform(0.6, 1.0)))
    look = make_lookalike(st, srng, gloves, table_y, float(zb))
    if look is not None and not look.moving:
        prims.append(Box(center=look.centre, half_size=(look.half_m, look.half_m * 0.8, look.half_m),
                         rotation=euler_rotation(0, srng.uniform(-40, 40), 0), rounding=0.005,
                         color=hsv_to_rgb(look.hsv), material=PLASTIC))
    return Layout(tuple(prims), shoulders, skin, shirt, {"left": shape, "right": shape}, tuple(kinds), float(zb),
                  gloves, sleeve, look)


def _clutter(rng: np.random.Generator, rgb, table_y: float, z_wall: float, near: bool):
    """One clutter object: on the table (in depth range) or on the wall (often out of range)."""
    mat: Material = PLASTIC if rng.random() < 0.5 else MATTE
    s = rng.uniform(0.03, 0.09)
    if near or rng.random() < 0.6:
        # Far enough that the table top under it is in view (v < ~470 px at 640x480): a
        # confuser below the image's edge tests nothing.
        z_lo = max(0.8 if near else 0.9, 2.4 * (table_y - s))
        z = rng.uniform(z_lo, max(z_lo + 0.05, 1.15 if near else 1.4))
        x = rng.uniform(-0.45, 0.45) * z
        kind = int(rng.integers(3))
        if kind == 0:
            return Box(center=(x, table_y - s, z), half_size=(s, s * rng.uniform(0.6, 1.4), s),
                       rotation=euler_rotation(0, rng.uniform(-45, 45), 0), rounding=0.005, color=rgb, material=mat)
        if kind == 1:
            return Sphere(center=(x, table_y - s, z), radius=s, color=rgb, material=mat)
        h = rng.uniform(0.06, 0.15)  # bottle / mug standing on the table
        return Capsule(a=(x, table_y - s, z), b=(x, table_y - s - h, z), radius=s * 0.7, color=rgb, material=mat)
    # Poster or frame on the wall: thin box just in front of it.
    z = z_wall - 0.01
    x, y = rng.uniform(-0.6, 0.6) * z, rng.uniform(-0.35, 0.2) * z
    return Box(center=(x, y, z), half_size=(rng.uniform(0.08, 0.25), rng.uniform(0.08, 0.2), 0.008),
               rotation=euler_rotation(0, 0, rng.normal(0, 3)), rounding=0.0, color=rgb, material=mat)


def _arm(wrist: np.ndarray, mcp: np.ndarray, shoulder: np.ndarray, outward: float, skin, shirt) -> list:
    """Forearm (skin rounded cone from just behind the wrist) and sleeve (capsule to the shoulder).

    ``outward`` is +1 for the person's left arm (image right), -1 for the right arm.
    """
    prox = wrist - mcp
    prox /= max(np.linalg.norm(prox), 1e-9)
    # The elbow rests below, outside and a little in front of the shoulder; the forearm
    # blends the hand's own axis with the direction to that rest, so the wrist never bends
    # by more than ~60 degrees and the elbow stays near the body.
    rest = shoulder + np.array([0.1 * outward, 0.3, -0.12]) - wrist
    rest /= max(np.linalg.norm(rest), 1e-9)
    d = 0.35 * prox + 0.65 * rest
    d /= max(np.linalg.norm(d), 1e-9)
    a = wrist + 0.03 * prox
    elbow = a + 0.26 * d
    return [RoundedCone(a=tuple(a), b=tuple(elbow), ra=0.024, rb=0.038, color=skin, material=SKIN),
            Capsule(a=tuple(elbow), b=tuple(shoulder), radius=0.045, color=shirt, material=MATTE)]


class SyntheticSequence:
    """A deterministic synthetic recording: ``frame(i)`` for i in range(n_frames).

    Frames are independent given (preset, seed, n_frames, intr), so they can be made in any
    order; the same arguments always give bit-identical frames.
    """

    def __init__(self, preset: ScenePreset | str, seed: int, n_frames: int,
                 intr: Intrinsics = DEFAULT_INTRINSICS, fps: int = FPS):
        self.preset = get_preset(preset) if isinstance(preset, str) else preset
        if n_frames < 1:
            raise ValueError(f"n_frames must be >= 1, got {n_frames}")
        self.seed, self.n_frames, self.intr, self.fps = int(seed), int(n_frames), intr, int(fps)
        p = self.preset
        self.layout = make_layout(np.random.default_rng([self.seed, _S_LAYOUT]), p,
                                  np.random.default_rng([self.seed, _S_STRESS]))
        self.sensor = replace(p.sensor, focal_baseline_px_m=intr.fx * p.baseline_m,
                              max_shadow_px=int(np.ceil(p.sensor.max_shadow_px * intr.width / 640)),
                              speckle_radius_px=p.sensor.speckle_radius_px * intr.width / 640,
                              noise_block_px=max(1, round(p.sensor.noise_block_px * intr.width / 640)))
        if intr.width != 640:
            # Misregistration is a physical offset: scale it with the resolution.
            s = intr.width / 640
            dx, dy = p.sensor.misregistration_px
            self.sensor = replace(self.sensor, misregistration_px=(dx * s, dy * s))
        # Hands stay at least 20 cm in front of the torso.
        zlo, zhi = p.motion.depth_range_m
        motion = replace(p.motion, fps=float(fps), depth_range_m=(zlo, max(zlo + 0.1, min(zhi, self.layout.body_z - 0.2))))
        self.theta = two_hand_motion(np.random.default_rng([self.seed, _S_MOTION]), self.n_frames, intr, motion)
        self._drift(np.random.default_rng([self.seed, _S_DRIFT]))

    def _drift(self, rng: np.random.Generator) -> None:
        p, n = self.preset, self.n_frames
        every = max(1, int(round(p.drift_interval_s * self.fps)))
        k = n // every + 2

        def track(sd, dims):
            return catmull_rom(rng.normal(0.0, sd, (k, dims)), n, every)

        self.hue_offset = track(p.hue_drift_deg / 2.0, 2) / 2.0  # degrees -> OpenCV H units (0-180)
        self.light_gain = 1.0 + track(p.light_intensity_drift, 1)[:, 0]
        self.light_angles = track(p.light_direction_drift_deg, 2)
        self.exposure = (1.0 + track(p.exposure_drift, 1)) * (1.0 + track(p.white_balance_drift, 3))
        if p.stress.exposure_ramp or p.stress.flicker_amp:
            srng = np.random.default_rng([self.seed, _S_STRESS, 1])
            self.exposure = self.exposure * gain_track(p.stress, n, self.fps, srng)[:, None]

    def glove_hsv(self, i: int) -> dict[str, tuple[float, float, float]]:
        """OpenCV HSV of each glove's albedo in frame ``i`` (base colour + hue drift)."""
        out = {}
        for k, (side, hsv) in enumerate((("left", self.layout.glove_hsv["left"]),
                                         ("right", self.layout.glove_hsv["right"]))):
            out[side] = ((hsv[0] + self.hue_offset[i, k]) % 180.0, hsv[1], hsv[2])
        return out

    def light(self, i: int) -> Light:
        """The light of frame ``i``: the default light turned and dimmed by the drift."""
        base = np.asarray(Light().direction)
        ax, ay = self.light_angles[i]
        d = euler_rotation(ax, ay, 0.0) @ base
        g = float(np.clip(self.light_gain[i], 0.3, 2.0))
        return Light(direction=tuple(d), ambient=0.35 * g, diffuse_intensity=0.7 * g)

    def scene(self, i: int) -> Scene:
        """The clean scene of frame ``i``."""
        lay = self.layout
        hsv = self.glove_hsv(i)
        hands, arms = [], []
        for side in ("left", "right"):
            h = HandInstance(theta=tuple(self.theta[side][i]), shape=lay.shapes[side], side=side,
                             glove_rgb=hsv_to_rgb(hsv[side]))
            j = h.geometry().joints
            hands.append(h)
            arms += _arm(j[0], j[5], lay.shoulders[side], 1.0 if side == "left" else -1.0,
                         lay.skin_rgb, lay.sleeve_rgb or lay.shirt_rgb)
        look = lay.lookalike
        if look is not None and look.moving:
            arms.append(Sphere(center=tuple(look.centre_at(i / self.fps)), radius=look.half_m,
                               color=hsv_to_rgb(look.hsv), material=PLASTIC))
        return Scene(hands=tuple(hands), primitives=lay.static + tuple(arms), light=self.light(i))

    def frame(self, i: int) -> SynthFrame:
        """Render frame ``i`` and apply the sensor model (see the module doc for the ground truth)."""
        if not 0 <= i < self.n_frames:
            raise IndexError(f"frame {i} out of range 0..{self.n_frames - 1}")
        sc = self.scene(i)
        r = render(sc, self.intr, want_color=True)
        rng = np.random.default_rng([self.seed, _S_FRAME, i])
        depth = apply_depth_effects(r.depth, self.sensor, rng)
        # Validity as stored: whole millimetres in [150, 1500] (the file's resolution).
        mm = np.rint(np.nan_to_num(depth, nan=0.0) * 1000.0)
        valid = (mm >= DEPTH_MIN_M * 1000) & (mm <= DEPTH_MAX_M * 1000)
        depth = np.where(valid, depth, np.nan).astype(np.float32)
        labels = np.where(valid, r.labels, 0).astype(np.uint8)
        color = apply_color_effects(r.color, self.sensor, rng, tuple(self.exposure[i]))
        visible = {s: bool(np.any(labels == (1 if s == "left" else 2))) for s in ("left", "right")}
        lt = sc.light
        light = np.array([lt.diffuse_intensity / 0.7, *lt.direction], dtype=np.float32)
        return SynthFrame(index=i, timestamp=i / self.fps, color=color, depth=depth, labels=labels,
                          clean_labels=r.labels, joints={s: r.joints[s].astype(np.float32) for s in r.joints},
                          visible=visible, glove_hsv=self.glove_hsv(i), light=light)

    def __iter__(self):
        for i in range(self.n_frames):
            yield self.frame(i)

    def attrs(self) -> dict:
        """Parameters to record beside the data (glove colours as RGB and OpenCV HSV)."""
        p, g = self.preset, self.layout.glove_hsv
        look = self.layout.lookalike
        stress = {} if look is None else {"lookalike": {"glove": look.glove, "hsv": list(look.hsv),
                                                        "moving": look.moving, "half_m": look.half_m}}
        if self.layout.sleeve_rgb is not None:
            stress["sleeve_hsv"] = list(rgb_to_hsv(self.layout.sleeve_rgb))
        return {
            "scene": p.name, "seed": self.seed, "fps": self.fps,
            "depth_range_m": [DEPTH_MIN_M, DEPTH_MAX_M],
            "glove_left_hsv": list(g["left"]), "glove_right_hsv": list(g["right"]),
            "glove_left_rgb": [round(c, 2) for c in hsv_to_rgb(g["left"])],
            "glove_right_rgb": [round(c, 2) for c in hsv_to_rgb(g["right"])],
            **({"stress": stress} if stress else {}),
            "preset": p.to_dict(), "sensor": asdict(self.sensor),
            "clutter_kinds": list(self.layout.clutter_kinds),
        }
