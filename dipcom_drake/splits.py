"""The evaluation protocol's seed ranges: one place that says which seeds are for what.

An episode's seed decides everything random about it: the arm starts and the scene
(``Task.randomize``), the demonstrator's choices, sensor noise and a learned policy's sampling
noise. The ranges never overlap:

| split       | seeds         | used for                                                        |
|-------------|---------------|-----------------------------------------------------------------|
| train       | 0 - 999       | demonstrations (``collect --seed 0``: episode k has seed k)     |
| selection   | 2000 - 2999   | every choice of settings (Ta, ensemble, sampling, KL weight, ...)|
| test        | 5000 - 5999   | the report: run once per shipped checkpoint, never to choose    |
| test_wide   | 7000 - 7999   | the report outside the training distribution: every variation   |
|             |               | range 1.5x wider                                                |

``evaluate --split NAME`` runs rollout i with seed ``first + i``. Seeds outside every range
(the 1000-1999 of earlier reports) get the scenario's own variation, unscaled.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SeedRange:
    # Name of the split (evaluate --split).
    name: str
    # First seed and number of seeds.
    first: int
    size: int
    # Every scene-variation range is multiplied by this for the split's seeds.
    variation_scale: float
    # What the split is for (one line for reports).
    purpose: str

    def __contains__(self, seed: int) -> bool:
        return self.first <= int(seed) < self.first + self.size

    @property
    def last(self) -> int:
        return self.first + self.size - 1


SPLITS: dict[str, SeedRange] = {
    r.name: r for r in (
        SeedRange("train", 0, 1000, 1.0, "demonstrations"),
        SeedRange("selection", 2000, 1000, 1.0, "choosing settings"),
        SeedRange("test", 5000, 1000, 1.0, "the report, once per shipped checkpoint"),
        SeedRange("test_wide", 7000, 1000, 1.5,
                  "the report outside the training distribution (ranges 1.5x)"),
    )
}
WIDE_SCALE = SPLITS["test_wide"].variation_scale


def split_of_seed(seed: int) -> SeedRange | None:
    """The split that holds `seed`, or None."""
    for split in SPLITS.values():
        if seed in split:
            return split
    return None


def variation_scale_of_seed(seed: int) -> float:
    """The scene-variation scale of the seed's split (1 outside every split)."""
    split = split_of_seed(seed)
    return 1.0 if split is None else split.variation_scale


def split_seeds(name: str, count: int, offset: int = 0) -> list[int]:
    """`count` seeds of split `name` from its first seed + `offset`; an error when they leave
    the split."""
    if name not in SPLITS:
        raise ValueError(f"unknown split {name!r}; splits: {', '.join(SPLITS)}")
    split = SPLITS[name]
    if count < 1 or offset < 0 or offset + count > split.size:
        raise ValueError(f"split {name!r} holds seeds {split.first}-{split.last}: "
                         f"{count} seeds from offset {offset} do not fit")
    return [split.first + offset + i for i in range(count)]


def describe_seeds(seeds) -> str:
    """'test 5000-5029' for a contiguous run of one split's seeds, else the range alone."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        return "no seeds"
    lo, hi = min(seeds), max(seeds)
    names = {getattr(split_of_seed(s), "name", None) for s in seeds}
    span = f"{lo}-{hi}" if hi > lo else f"{lo}"
    if len(names) == 1 and None not in names:
        return f"{names.pop()} {span}"
    return f"seeds {span}"
