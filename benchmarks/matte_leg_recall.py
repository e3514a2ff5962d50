"""Whether the mattes keep each subject's limbs: per subject, the fraction of (frame, camera,
joint) where the matte at the ground-truth joint's projection exceeds 0.5, for the legs (knees
and ankles) and the torso (Spine1, Spine3), under each ``open_radius`` of the default
``colour_distance`` matting.

    python -m benchmarks.matte_leg_recall [--capture data/synth] [--data_dir data/tfds/synth]
        [--radii 1,0] [--every 15]

It reads the test split of the capture's built ``pvh`` config (for the joints, the cameras and
the take of each frame), decodes every ``--every``-th frame of each test take from the
capture's videos and mattes it against the camera's clean plate (the take's own where it has
one, as the builder reads them: ``tcjax.formats.totalcapture``). A PVH multiplies the C views,
so a joint inside the mattes in a fraction p of the views survives in about p**C of the frames:
at p = 0.65 and 8 cameras, 3 %. Measured on the demo's capture (README, "What the demo
shows"): subject 5's legs at 0.65 with the default opening of 1 pixel, 0.96 without.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
from absl import app, flags

from tcjax import input as tcinput
from tcjax import matting, protocol
from tcjax.cameras import project
from tcjax.formats import totalcapture as tc
from tcjax.skeleton import TOTALCAPTURE_21

_CAPTURE = flags.DEFINE_string("capture", "data/synth", "capture folder (the videos, clean_plates/)")
_DATA_DIR = flags.DEFINE_string("data_dir", "data/tfds/synth", "tfds folder of its built configs")
_RADII = flags.DEFINE_list("radii", ["1", "0"], "open_radius values of colour_distance to compare")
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


def main(argv):
    del argv
    index = tc.index_capture(Path(_CAPTURE.value))
    radii = [int(r) for r in _RADII.value]
    limbs = {name: tuple(TOTALCAPTURE_21.indices(names)) for name, names in LIMBS.items()}
    source = tcinput.open_source("total_capture/pvh", "test", _DATA_DIR.value)
    hits: dict[tuple[int, int, str], list[bool]] = {}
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
            for radius in radii:
                matte = matting.soft_matte(image, plates[plate_path], open_radius=radius)
                for name, joints in limbs.items():
                    hits.setdefault((entry.subject, radius, name), []).extend(
                        _inside(matte, uv_Jx2, joints))
    for (subject, radius, name), inside in sorted(hits.items()):
        print(f"s{subject} open_radius={radius} {name}: {np.mean(inside):.3f} inside the matte "
              f"({len(inside)} joint views)")


if __name__ == "__main__":
    app.run(main)
