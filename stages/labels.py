"""Expert labels: ``datasets/<task>/labels.json`` + its reference image(s) (see ``sim_eval.recorder.labels``).

2D points on one reference frame, in groups (an object, or one planar part of it), each with a region
polygon. Optional further reference ``views`` label some groups again on other frames, where the object is
seen from another side. For prompt-chosen objects (fruit) ``ordered_names`` puts the named one first.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Labels:
    task: str
    image: np.ndarray  # (H, W, 3) RGB reference image
    points: dict[str, np.ndarray]  # name -> (2,)
    groups: dict[str, list[str]]
    regions: dict[str, np.ndarray]  # group -> (K, 2) polygon
    point_names: list[str]
    prompt_objects: list[str]
    views: list["Labels"] = field(default_factory=list)  # further reference frames (a subset of the groups)

    @classmethod
    def load(cls, path: Path) -> "Labels":
        path = Path(path)
        try:
            d = json.loads(path.read_text())
            main = cls(d["task"], _read_rgb(path.parent / d["image"]), _uv_dict(d["points"]), d["groups"],
                       _uv_dict(d["regions"]), d["point_names"], d.get("prompt_objects", []))
            for k, v in enumerate(d.get("views", [])):
                unknown = sorted(set(v["groups"]) - set(d["groups"]))
                if unknown:
                    raise ValueError(f"view {k} ({v['image']}) labels unknown groups {unknown}")
                missing = sorted({n for g in v["groups"] for n in d["groups"][g]} - set(v["points"]))
                if missing:
                    raise ValueError(f"view {k} ({v['image']}) lacks the points {missing}")
                main.views.append(cls(d["task"], _read_rgb(path.parent / v["image"]), _uv_dict(v["points"]),
                                      {g: d["groups"][g] for g in v["groups"]}, _uv_dict(v["regions"]),
                                      d["point_names"], main.prompt_objects))
            return main
        except (OSError, KeyError, ValueError, TypeError) as e:
            raise ValueError(f"labels {path}: {e}") from e

    def all_views(self) -> list["Labels"]:
        """The main reference and the further views, each a ``Labels`` of the groups it labels."""
        return [self] + self.views

    def rescaled(self, width: int, height: int) -> "Labels":
        """The labels on the reference image resized to (width, height) (frames at another resolution)."""
        import cv2

        sx, sy = width / self.image.shape[1], height / self.image.shape[0]
        s = np.array([sx, sy])
        sc = lambda uv: (uv + 0.5) * s - 0.5  # noqa: E731 - pixel centres at integers
        return Labels(self.task, cv2.resize(self.image, (width, height), interpolation=cv2.INTER_AREA),
                      {k: sc(v) for k, v in self.points.items()}, self.groups,
                      {k: sc(v) for k, v in self.regions.items()}, self.point_names, self.prompt_objects,
                      [v.rescaled(width, height) for v in self.views])


def _read_rgb(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"reference image {path} unreadable")
    return img[..., ::-1].copy()


def _uv_dict(d: dict) -> dict[str, np.ndarray]:
    return {k: np.array(v, float) for k, v in d.items()}


def ordered_names(labels: Labels, prompt: str | None) -> tuple[list[str], list[str]]:
    """(label names in output order, output names). With ``prompt_objects`` the object the prompt names
    comes first as ``target/<point>``, the others follow as ``other<k>/<point>``."""
    if not labels.prompt_objects:
        return labels.point_names, labels.point_names
    named = [o for o in labels.prompt_objects if prompt and o in prompt.lower()]
    if len(named) != 1:
        raise ValueError(f"the prompt {prompt!r} must name exactly one of {labels.prompt_objects}")
    order = named + [o for o in labels.prompt_objects if o != named[0]]
    src, dst = [], []
    for k, o in enumerate(order):
        for n in labels.point_names:
            if n.split("/")[0] == o:
                src.append(n)
                dst.append(("target" if k == 0 else f"other{k - 1}") + "/" + n.split("/", 1)[1])
    rest = [n for n in labels.point_names if n.split("/")[0] not in labels.prompt_objects]
    return src + rest, dst + rest
