"""The settings part of a default run directory's name (:meth:`kgrl.experiments.run_dir.RunDir.default`).

``kgrl train`` without ``--out`` writes to ``runs/ENV_ALGO-METHOD_sSEED`` plus the suffix below, so that
two trainings of different settings (the README's ``kgrl train`` and ``kgrl train --profile paper``) do
not meet in one directory, while the default run keeps the name it always had.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

from kgrl.experiments.config import RunConfig, preset
from kgrl.experiments.methods import method_of
from kgrl.knowledge.learned import ARTIFACT_SUFFIX

NAME_PART_MAX = 40  # characters of a knowledge or regulation set in a default run directory's name


def names_part(names: list[str]) -> str:
    """``names`` joined by ``+``, in filename-safe characters: an exported agent's file by its name without
    folder or suffix, any other character than a letter, digit, ``.``, ``_`` or ``-`` as ``-``; ``none`` for
    no names. A set that would otherwise read as another (a combination ``a+b`` or ``a|b``, a wrapper
    ``noisy(a,0.5)``, a file's folder left out) or that is long is cut and ends in a short hash of the whole,
    so sets stay apart."""
    short = [Path(n).stem if ("/" in n or n.endswith(ARTIFACT_SUFFIX)) else n for n in names] or ["none"]
    text = "+".join(re.sub(r"[^A-Za-z0-9._-]+", "-", n).strip("-.") or "x" for n in short)
    if len(text) > NAME_PART_MAX or any(c in n for n in names for c in "+|/("):
        digest = hashlib.sha1("\0".join(names).encode()).hexdigest()[:8]
        text = f"{text[: NAME_PART_MAX - 9].rstrip('-.+')}-{digest}"
    return text


def default_suffix(cfg: RunConfig) -> str:
    """What a default run directory's name adds to ``ENV_ALGO-METHOD_sSEED`` for ``cfg``'s settings:
    ``_PROFILE`` (not kgrl), ``_k-NAMES`` (knowledge other than the preset's; method rl has none) and
    ``_r-NAMES`` (regulations). The default run, the preset's knowledge under profile kgrl, adds nothing."""
    suffix = "" if cfg.profile == "kgrl" else f"_{cfg.profile}"
    preset_knowledge = list(preset(cfg.algo, cfg.env, cfg.profile).get("knowledge", []))
    if method_of(cfg).uses_knowledge and list(cfg.knowledge) != preset_knowledge:
        suffix += f"_k-{names_part(list(cfg.knowledge))}"
    if cfg.regulations:
        suffix += f"_r-{names_part(list(cfg.regulations))}"
    return suffix
