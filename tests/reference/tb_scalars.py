"""Print every scalar of a TensorBoard run directory as JSON {tag: [[step, value], ...]}, and the
"hyperparameters" text summary as a string, and every image summary, read with TensorBoard's own event reader (the reference
for deer's native event writer)."""
import json
import sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

acc = EventAccumulator(sys.argv[1], size_guidance={"scalars": 0, "tensors": 0, "images": 0})
acc.Reload()
out = {t: [[e.step, e.value] for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}
for t in acc.Tags()["tensors"]:
    if t.startswith("hyperparameters"):
        tp = acc.Tensors(t)[0].tensor_proto
        out["hyperparameters"] = tp.string_val[0].decode()
# images (deer's evaluation videos): [step, width, height, the encoding's first bytes, frames if a GIF]
for t in acc.Tags()["images"]:
    out["image:" + t] = []
    for e in acc.Images(t):
        frames = None
        if e.encoded_image_string[:6] in (b"GIF89a", b"GIF87a"):
            import io
            from PIL import Image
            frames = Image.open(io.BytesIO(e.encoded_image_string)).n_frames
        out["image:" + t].append([e.step, e.width, e.height, e.encoded_image_string[:6].decode("latin-1"), frames])
print(json.dumps(out))
