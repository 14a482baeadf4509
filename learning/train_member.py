"""One network of a PB-LSTM ensemble, trained in its own process (train.TrainEnsemble).

    python -m wbil.learning.train_member JOB.pt RESULT.pt

``JOB.pt`` (torch.save): {"sequences": Sequences, "config": TrainConfig, "budget": s or None}.
``RESULT.pt`` gets {"config": the PBLSTMConfig as a dict, "state_dict", "history"}; it is
written to a temporary name and renamed when complete.

A process of its own, started by its module name, and not a multiprocessing worker:
spawned workers re-import the caller's main module, and a user's script without a
``__main__`` guard would start trainings without end.
"""

from __future__ import annotations

import os
import sys
from dataclasses import asdict

import torch


def Main(job_path: str, result_path: str) -> None:
    from wbil.learning.train import TrainPBLSTM

    job = torch.load(job_path, map_location="cpu", weights_only=False)  # our own file
    config = job["config"]
    torch.set_num_threads(config.pblstm_threads)
    model, history = TrainPBLSTM(job["sequences"], config, job["budget"], progress=False)
    temp = f"{result_path}.partial"
    torch.save({"config": asdict(model.config), "state_dict": model.state_dict(), "history": history}, temp)
    os.replace(temp, result_path)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python -m wbil.learning.train_member JOB.pt RESULT.pt")
    Main(sys.argv[1], sys.argv[2])
