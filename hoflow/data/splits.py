"""Dataset splits and evaluation protocols of HO-Flow (which follows LatentHOI).

Sources: ``shared/reference/datasets.md`` §3.6-3.7 (GRAB), §4.9 (DexYCB), §5.2 (OakInk novel
objects), §6.4 (GraspXL) and the paper's appendix. Everything here is plain data plus tiny
functions, so the store, the loaders and the evaluation agree on one definition.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator, TypeVar

SPLITS = ("train", "test", "all")


@dataclass(frozen=True)
class Protocol:
    """How a dataset's sequences are cut for training / evaluation."""

    fps: float | None         # target frame rate (None: keep the dataset's)
    max_frames: int           # pad (repeat last frame) or truncate to this length
    start: str                # 'first_contact' | 'first_frame' | 'first_valid'
    max_per_prompt_test: int | None  # at most this many test sequences per text prompt


PROTOCOLS = {
    "grab": Protocol(fps=20.0, max_frames=160, start="first_contact", max_per_prompt_test=4),
    "dexycb": Protocol(fps=None, max_frames=96, start="first_valid", max_per_prompt_test=4),
    "oakink": Protocol(fps=None, max_frames=160, start="first_frame", max_per_prompt_test=None),
    "graspxl": Protocol(fps=None, max_frames=160, start="first_frame", max_per_prompt_test=None),
}


def check_split(split: str, source: str = "split") -> str:
    from hoflow.errors import InputError
    if split not in SPLITS:
        raise InputError(source, "split", f"one of {SPLITS}", got=repr(split))
    return split


# --------------------------------------------------------------------------- GRAB (§3.2, §3.6)

GRAB_OBJECTS = tuple("""airplane alarmclock apple banana binoculars bowl camera cubelarge
cubemedium cubesmall cup cylinderlarge cylindermedium cylindersmall doorknob duck elephant
eyeglasses flashlight flute fryingpan gamecontroller hammer hand headphones knife lightbulb mouse
mug phone piggybank pyramidlarge pyramidmedium pyramidsmall scissors spherelarge spheremedium
spheresmall stamp stanfordbunny stapler teapot toothbrush toothpaste toruslarge torusmedium
torussmall train watch waterbottle wineglass""".split())
GRAB_TEST_OBJECTS = ("apple", "mug", "train", "elephant")
GRAB_TEST_INTENTS = {
    "apple": ("eat", "lift", "offhand", "pass"),
    "mug": ("drink", "lift", "offhand", "pass", "toast"),
    "train": ("lift", "offhand", "pass", "play"),
    "elephant": ("inspect", "lift", "offhand", "pass"),
}
GRAB_RAW_FPS = 120.0


def grab_split(obj_name: str) -> str:
    """'test' for the 4 held-out objects, else 'train' (47 objects)."""
    return "test" if obj_name in GRAB_TEST_OBJECTS else "train"


def grab_prompt(obj_name: str, intent: str) -> str:
    """LatentHOI's prompt from the file-name tokens: "lift the apple", "on the flashlight"."""
    return f"{intent} the {obj_name}"


def grab_test_prompts() -> list[str]:
    """The 17 test (prompt, object) pairs as prompts."""
    return [grab_prompt(o, i) for o in GRAB_TEST_OBJECTS for i in GRAB_TEST_INTENTS[o]]


def parse_grab_name(stem: str) -> tuple[str, str]:
    """``mug_pass_1_Retake`` -> ('mug', 'pass'): object = first token, intent = second."""
    parts = stem.split("_")
    return parts[0], (parts[1] if len(parts) > 1 else "")


# --------------------------------------------------------------------------- DexYCB (§4.1, §4.9)

YCB_CLASSES = {
    1: "002_master_chef_can", 2: "003_cracker_box", 3: "004_sugar_box", 4: "005_tomato_soup_can",
    5: "006_mustard_bottle", 6: "007_tuna_fish_can", 7: "008_pudding_box", 8: "009_gelatin_box",
    9: "010_potted_meat_can", 10: "011_banana", 11: "019_pitcher_base", 12: "021_bleach_cleanser",
    13: "024_bowl", 14: "025_mug", 15: "035_power_drill", 16: "036_wood_block", 17: "037_scissors",
    18: "040_large_marker", 19: "051_large_clamp", 20: "052_extra_large_clamp",
    21: "061_foam_brick",
}
DEXYCB_TEST_OBJECTS = ("002_master_chef_can", "011_banana", "025_mug", "061_foam_brick")
DEXYCB_SUBJECTS = ("20200709-subject-01", "20200813-subject-02", "20200820-subject-03",
                   "20200903-subject-04", "20200908-subject-05", "20200918-subject-06",
                   "20200928-subject-07", "20201002-subject-08", "20201015-subject-09",
                   "20201022-subject-10")
DEXYCB_FPS = 30.0  # nominal camera rate; about 25 effective after sync (datasets.md §4.8)


def dexycb_split(ycb_name: str) -> str:
    return "test" if ycb_name in DEXYCB_TEST_OBJECTS else "train"


def dexycb_prompt(ycb_name: str) -> str:
    """'025_mug' -> 'pick up mug' (LatentHOI's loader form, numeric prefix dropped)."""
    return "pick up " + " ".join(ycb_name.split("_")[1:])


# --------------------------------------------------------------------------- OakInk (§5.2)

OAKINK_INTENTS = {
    "binoculars": ("see", "offhand"), "bowl": ("drink", "pass"),
    "camera": ("takepicture", "browse"), "can": ("inspect", "offhand"),
    "drill": ("pass", "lift"), "eyeglasses": ("clean", "wear"), "flashlight": ("on", "offhand"),
    "fryingpan": ("cook", "pass"), "gamecontroller": ("play", "lift"),
    "hammers": ("use", "pass"), "headphones": ("use", "offhand"), "knife": ("chop", "peel"),
    "lightbulb": ("pass", "screw"), "mouse": ("use", "offhand"), "mug": ("drink", "toast"),
    "phone": ("call", "pass"), "teapot": ("pour", "lift"), "toothbrush": ("brush", "lift"),
    "wineglass": ("drink", "toast"), "waterbottle": ("open", "shake", "drink", "pour"),
}
OAKINK_CATEGORIES = tuple(sorted(OAKINK_INTENTS))  # 20 categories x 5 objects = 100 meshes


def oakink_category(mesh_stem: str) -> str:
    """``eyeglasses_maya_10`` -> 'eyeglasses' (the part before the first '_')."""
    return mesh_stem.split("_")[0]


def oakink_prompts(category: str) -> list[str]:
    """``f"{action} the {category}"`` for every GRAB intent of the category (210 pairs total)."""
    return [f"{a} the {category}" for a in OAKINK_INTENTS.get(category, ())]


# --------------------------------------------------------------------------- GraspXL (§6.4)

GRASPXL_FPS = 100.0
GRASPXL_FRAMES = 155
GRASPXL_NUM_TEST_FILES = 5000  # LatentHOI: the first 5,000 files (sorted) are the test split
GRASPXL_SUPPORT_Z = 0.5


def graspxl_split(file_index: int, num_test: int = GRASPXL_NUM_TEST_FILES) -> str:
    return "test" if file_index < num_test else "train"


# --------------------------------------------------------------------------- helpers

T = TypeVar("T")


def cap_per_prompt(items: Iterable[T], k: int | None, prompt_of: Callable[[T], str]) -> Iterator[T]:
    """Yield items, keeping at most ``k`` per prompt (LatentHOI's 4-per-text test cap)."""
    seen: dict[str, int] = defaultdict(int)
    for it in items:
        p = prompt_of(it)
        if k is None or seen[p] < k:
            seen[p] += 1
            yield it
