"""Which networks of a trained ensemble to keep: the subset whose free run aims best.

A PB-LSTM's teacher-forced loss says little about its closed loop; what a run does
depends on how the networks' mean behaves when it is fed its own commands. On the
cloth one network of four can spoil the ensemble's reach: training seed 0's four aim
18 cm off in the free run and did 14 / 20 in closed loop, while the three without its
fourth aim 2.4 cm off (docs/learning.md, "Keeping the networks that aim"). So
``SelectMembers`` scores every subset of ``keep`` of the trained networks by the aim
probe's free run on the training demonstrations (learning/aim_probe.py
``AimOfPolicy``: the demonstrations' own observations, the networks' mean command fed
back, the aim at the first grasp judged by a ridge map from command to layout) and
keeps the subset with the smallest aim error (``AimErrorCm``, the length of the x and y
rms errors). It uses the training demonstrations only: no evaluation layout is seen.

    wbil train --data DIR --out RUN --ensemble 6 --select-members 4
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time

from wbil.learning.aim_probe import AIM_FRACTION, AimErrorCm, AimOfPolicy
from wbil.learning.checkpoint import Run

# The most subsets SelectMembers scores (each takes a free run over the demonstrations:
# 3-7 s for 34 cloth demonstrations on this machine); C(8, 4) = 70, C(6, 4) = 15.
MAX_SUBSETS = 70


def RunWithMembers(run: Run, members: list[int]) -> Run:
    """``run`` with only its networks ``members`` (indices into [run.pblstm, *run.extra_pblstms],
    in that order; the first becomes the run's pblstm)."""
    networks = [run.pblstm, *run.extra_pblstms]
    if not members or len(set(members)) != len(members) or not all(0 <= k < len(networks) for k in members):
        raise ValueError(f"members {members} must be distinct indices of the run's {len(networks)} networks")
    return dataclasses.replace(run, pblstm=networks[members[0]], extra_pblstms=[networks[k] for k in members[1:]])


def SelectMembers(run: Run, episodes, keep: int, fraction: float = AIM_FRACTION) -> dict:
    """Scores every subset of ``keep`` of ``run``'s networks by the aim probe on ``episodes``
    (the training demonstrations, trimmed as trained) and returns {"kept": the best subset's
    indices, "aim_error_cm": its score, "all_aim_error_cm": the score of all the networks,
    "subsets": [{"members", "aim_error_cm", "rms_cm": [x, y]}, ...] best first,
    "seconds"}. ValueError for a ``keep`` outside [1, networks] or more than MAX_SUBSETS
    subsets to score."""
    from wbil.learning.policy import Policy, PolicyConfig

    start = time.monotonic()
    count = 1 + len(run.extra_pblstms)
    if not 1 <= keep <= count:
        raise ValueError(f"select_members {keep} must be within [1, {count}] (the ensemble's networks)")
    if math.comb(count, keep) > MAX_SUBSETS:
        raise ValueError(
            f"keeping {keep} of {count} networks means scoring {math.comb(count, keep)} subsets, "
            f"more than {MAX_SUBSETS}; train fewer networks"
        )

    def Score(members) -> tuple[float, list[float]]:
        policy = Policy(RunWithMembers(run, list(members)), PolicyConfig())
        result = AimOfPolicy(policy, episodes, fraction, hands=False)
        error = AimErrorCm(result)
        return (error if math.isfinite(error) else math.inf), [result["x"]["rms_cm"], result["y"]["rms_cm"]]

    rows = []
    for members in itertools.combinations(range(count), keep):
        error, rms = Score(members)
        rows.append({"members": list(members), "aim_error_cm": round(error, 3), "rms_cm": rms})
    rows.sort(key=lambda row: (row["aim_error_cm"], row["members"]))
    everyone = next((r for r in rows if len(r["members"]) == count), None)
    all_error = everyone["aim_error_cm"] if everyone else round(Score(range(count))[0], 3)
    if not math.isfinite(rows[0]["aim_error_cm"]):
        raise ValueError("no subset of the ensemble gives a finite aim error")
    return {
        "kept": rows[0]["members"],
        "aim_error_cm": rows[0]["aim_error_cm"],
        "all_aim_error_cm": all_error,
        "subsets": rows,
        "seconds": round(time.monotonic() - start, 1),
    }
