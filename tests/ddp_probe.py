"""Runs ``dipcom_drake.train.main`` under torchrun and records, per rank, what DDP saw.

    torchrun --standalone --nproc-per-node 2 tests/ddp_probe.py RECORD_DIR TRAIN_ARGS...

Training itself is unchanged: the probe only wraps ``DistributedDataParallel.forward`` to note
the samples (episode, frame) of every batch the rank trained on and to keep the module, whose
weights it writes after ``main`` returns: RECORD_DIR/rank<r>.json (samples) and
RECORD_DIR/rank<r>.safetensors (weights). Used by tests/test_train_ddp.py.
"""

import json
import os
import sys

import torch
from safetensors.torch import save_file

from dipcom_drake import train


def main() -> int:
    record_dir, argv = sys.argv[1], sys.argv[2:]
    rank = int(os.environ["RANK"])
    samples, modules = [], []
    ddp = torch.nn.parallel.DistributedDataParallel
    original_forward = ddp.forward

    def forward(self, batch, *args, **kwargs):
        modules[:] = [self.module]
        samples.append(list(zip(batch["episode_index"].tolist(), batch["frame_index"].tolist())))
        return original_forward(self, batch, *args, **kwargs)

    ddp.forward = forward
    code = train.main(argv)
    with open(os.path.join(record_dir, f"rank{rank}.json"), "w") as f:
        json.dump({"rank": rank, "world_size": int(os.environ["WORLD_SIZE"]),
                   "batches": samples}, f)
    state = {k: v.detach().cpu().clone() for k, v in modules[0].state_dict().items()}
    save_file(state, os.path.join(record_dir, f"rank{rank}.safetensors"))
    return code


if __name__ == "__main__":
    sys.exit(main())
