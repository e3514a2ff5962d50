"""Whether the mattes keep each subject's limbs and nothing else: per subject, the fraction of
(frame, camera, joint) where the matte at the ground-truth joint's projection exceeds 0.5, for
the legs (knees and ankles) and the torso (Spine1, Spine3), and the fraction of the image that
is false foreground (matte > 0.05 further than 20 pixels from every joint's projection), under
each variant of the default ``colour_distance`` matting.

    python -m benchmarks.matte_leg_recall [--capture data/synth] [--data_dir data/tfds/synth]
        [--variants default "open_radius=1 min_blob_fraction=0"] [--every 15]

A variant is ``default`` or space-separated ``name=value`` parameters of
``tcjax.streams.matting.ColourDistanceParams``; the second above mattes without the size filter,
with an opening of radius 1 in its place.

It reads the test split of the capture's built ``pvh`` config (for the joints, the cameras and
the take of each frame), decodes every ``--every``-th frame of each test take from the
capture's videos and mattes it against the camera's clean plate (the take's own where it has
one, as the builder reads them: ``tcjax.formats.totalcapture``). A PVH multiplies the C views,
so a joint inside the mattes in a fraction p of the views survives in about p**C of the frames:
at p = 0.65 and 8 cameras, 3 %. On the demo's capture (docs/protocol.md, "The mattes' specks"):
subject 5's legs at 0.65 with the opening of 1 pixel, 0.92 with the size filter (the default
``min_blob_fraction``), and false foreground 4.3 ‰ against 3.3 ‰.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np
from absl import app, flags

from tcjax.data import input as tcinput
from tcjax.data import protocol
from tcjax.formats import totalcapture as tc
from tcjax.geometry.cameras import project
from tcjax.geometry.skeleton import TOTALCAPTURE_21
from tcjax.streams import matting

_CAPTURE = flags.DEFINE_string("capture", "data/synth",
                               "capture folder (the videos, clean_plates/)")
_DATA_DIR = flags.DEFINE_string("data_dir", "data/tfds/synth", "tfds folder of its built configs")
_VARIANTS = flags.DEFINE_multi_string(
    "variants", ["default", "open_radius=1 min_blob_fraction=0"],
    "matting variants to compare: 'default' or space-separated name=value parameters")
_EVERY = flags.DEFINE_integer("every", 15, "one test frame in this many, per take")

LIMBS = {"legs": ("RightLeg", "LeftLeg", "RightFoot", "LeftFoot"), "torso": ("Spine1", "Spine3")}


def _inside(matte_HxW: np.ndarray, uv_Jx2: np.ndarray, joints: tuple[int, ...]) -> list[bool]:
    """Whether the matte exceeds 0.5 at each of ``joints``' pixels that lie in the image."""
    out = []
    for j in joints:
        u, v = np.round(uv_Jx2[j]).astype(int)
        if 0 <= v < matte_HxW.shape[0] and 0 <= u < matte_HxW.shape[1]:
            out.append(bool(matte_HxW[v, u] > 0.5))
    return out


FALSE_RADIUS_PX = 20
"""Pixels further than this from every joint's projection count as background."""


def parse_variant(text: str) -> dict[str, object]:
    """``'default'`` → {}; ``'open_radius=1 min_blob_fraction=0'`` → those parameters, each of
    its field's type in ``matting.ColourDistanceParams``."""
    if text.strip() == "default":
        return {}
    types = {f.name: type(f.default) for f in dataclasses.fields(matting.ColourDistanceParams)}
    params: dict[str, object] = {}
    for item in text.split():
        name, sep, value = item.partition("=")
        if not sep or name not in types:
            raise ValueError(f"--variants: expected 'default' or name=value items naming "
                             f"fields of ColourDistanceParams, got {item!r} in {text!r}")
        params[name] = value.lower() == "true" if types[name] is bool else types[name](value)
    return params


def _false_fraction(matte_HxW: np.ndarray, uv_Jx2: np.ndarray) -> float:
    """Fraction of the image with matte > 0.05 further than FALSE_RADIUS_PX from every joint."""
    rows, cols = np.mgrid[:matte_HxW.shape[0], :matte_HxW.shape[1]]
    near = np.zeros(matte_HxW.shape, bool)
    for u, v in uv_Jx2:
        near |= (cols - u) ** 2 + (rows - v) ** 2 < FALSE_RADIUS_PX ** 2
    return float(np.mean((matte_HxW > 0.05) & ~near))


def main(argv):
    del argv
    index = tc.index_capture(Path(_CAPTURE.value))
    variants = {text: parse_variant(text) for text in _VARIANTS.value}
    limbs = {name: tuple(TOTALCAPTURE_21.indices(names)) for name, names in LIMBS.items()}
    source = tcinput.open_source("total_capture/pvh", "test", _DATA_DIR.value)
    hits: dict[tuple[int, str, str], list[bool]] = {}
    false: dict[tuple[int, str], list[float]] = {}
    plates: dict[Path, np.ndarray] = {}  # each plate read once
    for i in range(len(source)):
        example = source[i]
        frame = int(example["frame"])
        if frame % _EVERY.value:
            continue
        entry = index.get(int(example["subject"]), tcinput.take_name(example))
        cameras = protocol.cameras_from_example(example)
        numbers = [int(k) for k in np.asarray(example["camera_numbers"])]
        for c, number in enumerate(numbers):
            image = tc.read_video(entry.video(number), frame, frame + 1)[0]
            plate_path = entry.clean_plates[number]
            if plate_path not in plates:
                plates[plate_path] = tc.read_clean_plate(plate_path)
            uv_Jx2 = np.asarray(project(jax.tree.map(lambda a, c=c: a[c], cameras),
                                        np.asarray(example["joints"]))[0])
            for text, params in variants.items():
                matte = matting.soft_matte(image, plates[plate_path], **params)
                for name, joints in limbs.items():
                    hits.setdefault((entry.subject, text, name), []).extend(
                        _inside(matte, uv_Jx2, joints))
                false.setdefault((entry.subject, text), []).append(_false_fraction(matte, uv_Jx2))
    for (subject, text, name), inside in sorted(hits.items()):
        print(f"s{subject} [{text}] {name}: {np.mean(inside):.3f} inside the matte "
              f"({len(inside)} joint views)")
    for (subject, text), fractions in sorted(false.items()):
        print(f"s{subject} [{text}] false foreground: {1e3 * np.mean(fractions):.2f} ‰ of the "
              f"image ({len(fractions)} views)")


if __name__ == "__main__":
    app.run(main)
