"""tests/export.rs's PyTorch side: loads an export folder with its
trainer_qnet.py, runs the observations (raw little-endian f32, N rows) and
prints the Q-values and greedy actions as JSON."""
import json
import sys

import numpy as np
import torch

folder, obs_path, dim = sys.argv[1], sys.argv[2], int(sys.argv[3])
sys.path.insert(0, folder)
import trainer_qnet  # noqa: E402

net = trainer_qnet.load(folder)
keys = sorted(net.state_dict().keys())
file_keys = sorted(trainer_qnet.read_safetensors(f"{folder}/model.safetensors").keys())
obs = torch.from_numpy(np.fromfile(obs_path, dtype="<f4").reshape(-1, dim))
torch.set_num_threads(1)
with torch.no_grad():
    q = net(obs)
print(json.dumps({"keys_match": keys == file_keys, "q": q.tolist(), "actions": net.act(obs).tolist()}))
