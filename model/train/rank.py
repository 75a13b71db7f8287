"""``python -m model.train.rank CONFIG.json``: one process of a training run whose settings
are a :class:`~model.train.loop.TrainConfig` saved as JSON.

The workspace retrain job writes its run's config once and starts this under ``torchrun``,
one process per rank, so every rank trains with exactly the settings the job resolved
(no command line rebuilt in between). Each rank names, on stderr, the file it read and
what it held, so the run's log shows what every rank trained with.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from common.errors import TeelabError


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        sys.stderr.write("usage: python -m model.train.rank CONFIG.json\n")
        return 2
    from model.train.loop import TrainConfig, train

    try:
        config = TrainConfig.load(Path(args[0]))
        sys.stderr.write(f"rank {os.environ.get('RANK', '0')} trains with {args[0]}: "
                         f"{json.dumps(config.to_json(), sort_keys=True)}\n")
        result = train(config)
    except TeelabError as exc:
        sys.stderr.write(f"teelab: error: {exc}\n")
        return 2
    return 130 if result.interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
