"""Print every scalar of a TensorBoard run directory as JSON {tag: [[step, value], ...]}, and the
"hyperparameters" text summary as a string, read with TensorBoard's own event reader (the reference
for deer's native event writer)."""
import json
import sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

acc = EventAccumulator(sys.argv[1], size_guidance={"scalars": 0, "tensors": 0})
acc.Reload()
out = {t: [[e.step, e.value] for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}
for t in acc.Tags()["tensors"]:
    if t.startswith("hyperparameters"):
        tp = acc.Tensors(t)[0].tensor_proto
        out["hyperparameters"] = tp.string_val[0].decode()
print(json.dumps(out))
