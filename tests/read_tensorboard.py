"""Read a run folder's TensorBoard event files with TensorBoard's own reader
and print what it found as JSON: {"scalars": {tag: [[step, value], ...]},
"texts": {tag: [text, ...]}}. Used by tests/tensorboard.rs; needs the
`tensorboard` package (scripts/test installs it into the libtorch venv).

    python tests/read_tensorboard.py RUN_DIR
"""

import json
import sys

from tensorboard.backend.event_processing import event_accumulator


def main(run_dir):
    acc = event_accumulator.EventAccumulator(
        run_dir, size_guidance={event_accumulator.SCALARS: 0, event_accumulator.TENSORS: 0}
    )
    acc.Reload()
    tags = acc.Tags()
    scalars = {
        tag: [[e.step, e.value] for e in acc.Scalars(tag)] for tag in tags.get("scalars", [])
    }
    texts = {}
    for tag in tags.get("tensors", []):
        texts[tag] = [
            b"".join(e.tensor_proto.string_val).decode("utf-8") for e in acc.Tensors(tag)
        ]
    print(json.dumps({"scalars": scalars, "texts": texts}))


if __name__ == "__main__":
    main(sys.argv[1])
