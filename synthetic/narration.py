"""Narration generator: auto-caption-like timed cues with varied wording, filler talk and timing offsets.

This module holds the generator's own vocabulary.  The project's evaluation queries are written
separately and must not be drawn from these lists.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CAR_NAMES = {
    "honda_civic_8g": ["Honda Civic", "2008 Civic", "eighth gen Civic", "Civic"],
    "honda_accord_7g": ["Honda Accord", "2005 Accord", "seventh generation Accord", "Accord"],
    "ford_focus_mk3": ["Ford Focus", "2014 Focus", "Focus mark three", "Focus"],
    "ford_explorer_5g": ["Ford Explorer", "2013 Explorer", "fifth gen Explorer", "Explorer"],
    "toyota_corolla_e140": ["Toyota Corolla", "2010 Corolla", "Corolla"],
    "toyota_prius_xw20": ["Toyota Prius", "2007 Prius", "second generation Prius", "Prius"],
}

TASK_PHRASES = {
    "air_filter": ["replace the engine air filter", "change the air filter", "swap out the air cleaner"],
    "spark_plugs": ["change the spark plugs", "replace the plugs", "do a tune up with new spark plugs"],
    "battery": ["replace the battery", "swap the car battery", "put in a new battery"],
    "oil_level": ["check the oil level", "check your engine oil", "see if you need oil"],
    "coolant": ["top off the coolant", "add antifreeze", "check the coolant level"],
    "brake_fluid": ["check the brake fluid", "top up the brake fluid", "inspect your brake fluid level"],
}

NAMES = {
    "air_filter": [
        "air filter",
        "engine air filter",
        "air cleaner",
        "air filter housing",
        "air box",
        "filter box",
        "intake filter",
    ],
    "brake_fluid_reservoir": [
        "brake fluid reservoir",
        "brake fluid tank",
        "master cylinder reservoir",
        "brake reservoir",
        "brake fluid bottle",
    ],
    "negative_battery_cable": [
        "negative battery cable",
        "negative terminal",
        "negative cable",
        "ground cable",
        "black cable",
        "minus side",
    ],
    "positive_battery_cable": [
        "positive battery cable",
        "positive terminal",
        "positive cable",
        "red cable",
        "plus side",
        "red terminal",
    ],
    "dipstick": ["dipstick", "oil dipstick", "oil level stick", "dip stick", "yellow loop", "oil gauge"],
    "spark_plugs": ["spark plugs", "coil packs", "ignition coils", "plugs", "coils"],
    "coolant_reservoir": [
        "coolant reservoir",
        "coolant tank",
        "overflow bottle",
        "antifreeze reservoir",
        "expansion tank",
    ],
}

ACTIONS = {
    "air_filter": [
        "unclip the {n}",
        "pop the lid on the {n}",
        "pull the old element out of the {n}",
        "drop the new filter into the {n}",
        "the {n} clips come off by hand",
        "look how dirty this {n} is",
    ],
    "brake_fluid_reservoir": [
        "check the level on the {n}",
        "the fluid should sit between min and max on the {n}",
        "twist the cap off the {n}",
        "only use fresh fluid in the {n}",
        "wipe the cap of the {n} before you open it",
    ],
    "negative_battery_cable": [
        "always take off the {n} first",
        "loosen the nut on the {n}",
        "tuck the {n} out of the way",
        "wiggle the {n} off the post",
    ],
    "positive_battery_cable": [
        "flip the cover up on the {n}",
        "now undo the {n}",
        "the {n} goes back on first",
        "careful not to touch metal with the {n}",
    ],
    "dipstick": [
        "pull out the {n}",
        "wipe the {n} with a rag",
        "push the {n} all the way back in",
        "read the level on the {n}",
        "the oil should be between the two dots on the {n}",
    ],
    "spark_plugs": [
        "unplug the connectors on the {n}",
        "pull the {n} straight up",
        "unbolt the {n}",
        "blow out the wells before removing the {n}",
        "torque the {n} to spec",
    ],
    "coolant_reservoir": [
        "never open the {n} when it's hot",
        "fill the {n} up to the line",
        "check the level on the side of the {n}",
    ],
}

GENERIC = [
    "this is the {n}",
    "you can see the {n} right here",
    "right here we have the {n}",
    "the {n} is {where}",
    "so here's the {n}",
    "let's take a look at the {n}",
    "now find the {n}",
    "okay so the {n} is {where}",
    "this right here is your {n}",
]

INTRO = [
    "hey guys welcome back to the channel",
    "what's up everybody",
    "hi, today I'm working on my {car}",
    "in this video I'll show you how to {task} on a {car}",
    "alright so today we're going to {task}",
    "this is a really easy job you can do at home",
    "hey everyone, quick video today",
]

MIDDLE = [
    "make sure the engine is cool",
    "it's pretty straightforward",
    "you don't need any special tools",
    "let me get a better angle here",
    "sorry about the lighting",
    "take your time with this",
    "as you can see it's been a while",
    "I'll put the part number in the description",
    "grab a ten millimeter socket",
    "this saves you a trip to the dealer",
    "hold on one second",
]

OUTRO = [
    "and that's it, you're done",
    "thanks for watching",
    "don't forget to like and subscribe",
    "see you in the next one",
    "if this helped you leave a comment",
    "hit that subscribe button",
]

CROSS = [
    "we won't need the {n} today",
    "don't confuse it with the {n}",
    "you'll see the {n} {where} too",
    "ignore the {n} for now",
]


@dataclass
class Cue:
    """A caption: [start, end] seconds, text, the object it refers to (target id, distractor part or None)."""

    start: float
    end: float
    text: str
    part: str | None


def where_phrase(p: np.ndarray, half_width: float, depth: float, rng: np.random.Generator) -> str:
    """Location words for a point (3,) in the car frame (x = driver side, y rearwards)."""
    words = []
    if abs(p[0]) > 0.3 * half_width:
        words.append(
            rng.choice(
                ["on the driver side", "on the left side"]
                if p[0] > 0
                else ["on the passenger side", "on the right side"]
            )
        )
    if p[1] > 0.72 * depth:
        words.append(rng.choice(["near the firewall", "at the back of the engine bay", "by the windshield"]))
    elif p[1] < 0.3 * depth:
        words.append(rng.choice(["at the front", "right behind the radiator", "up front"]))
    else:
        words.append(rng.choice(["on top of the engine", "in the middle", "next to the engine"]))
    return " ".join(words[: int(rng.integers(1, len(words) + 1))])


def _mention(part: str, where: str, rng: np.random.Generator, used: set[str]) -> str:
    """A sentence naming ``part`` with a synonym; templates are not repeated within a video."""
    pool = [t for t in ACTIONS.get(part, []) + GENERIC if t not in used] or GENERIC
    template = str(rng.choice(pool))
    used.add(template)
    return template.format(n=str(rng.choice(NAMES[part])), where=where)


_DROP_ORDER = ("cross", "middle", "intro2", "outro")  # what to leave out first when a video is short


def make_cues(
    task: str,
    car: str,
    duration: float,
    dwells: list[tuple[str, float, float]],
    wheres: dict[str, str],
    cross_part: str | None,
    rng: np.random.Generator,
) -> list[Cue]:
    """Cues for a video of ``duration`` s.  ``dwells``: (part, start, end) when each focus part is on
    screen; mentions are shifted by up to ~2.5 s like auto-captions, and some cues overlap."""
    car_name = str(rng.choice(CAR_NAMES[car]))
    task_phrase = str(rng.choice(TASK_PHRASES[task]))
    items: list[tuple[float, str, str | None, str]] = [
        (0.1, str(rng.choice(INTRO)).format(car=car_name, task=task_phrase), None, "intro")
    ]
    if rng.random() < 0.6:
        items.append((1.6, str(rng.choice(INTRO[3:])).format(car=car_name, task=task_phrase), None, "intro2"))
    if cross_part is not None and rng.random() < 0.5:
        n = rng.choice(NAMES[cross_part])
        text = str(rng.choice(CROSS)).format(n=n, where=wheres.get(cross_part, "over there"))
        items.append((dwells[0][1] * 0.7, text, cross_part, "cross"))
    used: set[str] = set()
    for part, t0, t1 in dwells:
        k = int(np.clip((t1 - t0) / 2.2, 1, 3))
        for j in range(k):
            t = max(1.0, t0 + (t1 - t0) * (j + 0.3) / k + rng.uniform(-2.5, 2.5))
            items.append((t, _mention(part, wheres.get(part, "right here"), rng, used), part, "mention"))
        if t1 - t0 > 4 and rng.random() < 0.7:
            items.append((rng.uniform(t0, t1), str(rng.choice(MIDDLE)), None, "middle"))
    items.append((duration - 2.0 + rng.uniform(-0.5, 0.3), str(rng.choice(OUTRO)), None, "outro"))
    lengths = [float(np.clip(0.32 * len(it[1].split()) + rng.uniform(0.6, 1.1), 1.2, 4.0)) for it in items]
    for kind in _DROP_ORDER:  # keep the mentions: drop filler until the talk fits the video
        while sum(lengths) > 1.25 * duration and any(it[3] == kind for it in items):
            i = max(i for i, it in enumerate(items) if it[3] == kind)
            del items[i], lengths[i]
    return _time_cues(
        [(it[0], it[1], it[2], ln) for it, ln in zip(items, lengths, strict=True)], duration, rng
    )


def _time_cues(
    items: list[tuple[float, str, str | None, float]], duration: float, rng: np.random.Generator
) -> list[Cue]:
    """Sort (time, text, part, length) by time and lay them out; about a third overlap their predecessor."""
    items = sorted(items, key=lambda it: it[0])
    cues: list[Cue] = []
    prev_start, prev_end = -1.0, 0.0
    for t, text, part, length in items:
        start = max(0.0, t, prev_start + 0.8)
        if rng.random() < 0.65:
            start = max(start, prev_end)
        start = min(start, duration - 1.0)
        end = min(duration, start + length)
        cues.append(Cue(round(start, 3), np.floor(end * 1000) / 1000, text, part))
        prev_start, prev_end = start, end
    return cues


def _stamp(t: float) -> str:
    ms = int(round(t * 1000))
    h, ms = divmod(ms, 3_600_000)
    m, ms = divmod(ms, 60_000)
    s, ms = divmod(ms, 1000)
    return f"{h:02d}:{m:02d}:{s:02d},{ms:03d}"


def to_srt(cues: list[Cue]) -> str:
    """SubRip text of the cues (1-based indices, ``HH:MM:SS,mmm --> HH:MM:SS,mmm``)."""
    blocks = [f"{i}\n{_stamp(c.start)} --> {_stamp(c.end)}\n{c.text}\n" for i, c in enumerate(cues, 1)]
    return "\n".join(blocks)
