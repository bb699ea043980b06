"""The one progress-bar style of every command: tqdm on stderr, with time elapsed and left.

``label: 42%|████▏     | 5/12 frame [00:03<00:04, 1.6frame/s]`` — stdout stays for results
(tables, JSON), so a bar never mixes into output that is piped on.
"""

from __future__ import annotations

import sys

BAR_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} {unit} [{elapsed}<{remaining}, {rate_fmt}{postfix}]"
"""Every bar's layout (``remaining`` is tqdm's estimate of the time left; ``postfix``, set by
``bar.set_postfix_str``, e.g. how many objects were dropped)."""


def progress(
    iterable=None,
    *,
    desc: str,
    unit: str,
    total: int | None = None,
    leave: bool = True,
    disable: bool | None = False,
):
    """A tqdm bar over ``iterable`` (or a manual one of ``total`` steps) on stderr.
    ``disable=None`` hides it when stderr is not a terminal."""
    from tqdm import tqdm

    return tqdm(
        iterable,
        desc=desc,
        unit=unit,
        total=total,
        leave=leave,
        disable=disable,
        file=sys.stderr,
        bar_format=BAR_FORMAT,
        dynamic_ncols=True,
    )
