"""A trainer Q-network rebuilt in PyTorch (written by `trainer export --format torch`).

    import trainer_qnet
    net = trainer_qnet.load("runs/.../export-torch")   # an nn.Module in eval mode
    q = net(obs)                 # [B, n_actions] Q-values (obs: [B, obs_dim] float)
    actions = net.act(obs)       # greedy actions, as `trainer eval` takes them

The folder holds `model.safetensors` (the run's weights, names unchanged) and
`architecture.json` (what the names do not say: the input's shape, the conv
strides, C51's atoms and support). The module's `state_dict()` keys are the
safetensors names, so `net.load_state_dict(...)` takes the file as it is.
Noisy layers keep their σ parameters and act on their mean weights, as
trainer's greedy evaluation does. Needs torch alone (the safetensors file is
read here, without the safetensors package).
"""

import json
import re
import struct
from pathlib import Path

import torch
from torch import nn

_DTYPES = {"F32": torch.float32, "F64": torch.float64, "F16": torch.float16, "BF16": torch.bfloat16,
           "I64": torch.int64, "I32": torch.int32, "U8": torch.uint8}


def read_safetensors(path):
    """The tensors of a safetensors file, by name."""
    data = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    body = memoryview(data)[8 + n:]
    tensors = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        start, end = info["data_offsets"]
        raw = bytearray(body[start:end])
        t = torch.frombuffer(raw, dtype=_DTYPES[info["dtype"]]) if raw else torch.empty(0)
        tensors[name] = t.reshape(info["shape"]).clone()
    return tensors


class NoisyLinear(nn.Module):
    """Factorised-Gaussian layer: μ (`weight`, `bias`) and σ; evaluated on μ."""

    def __init__(self, n_in, n_out):
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(n_out, n_in))
        self.bias = nn.Parameter(torch.zeros(n_out))
        self.weight_sigma = nn.Parameter(torch.zeros(n_out, n_in))
        self.bias_sigma = nn.Parameter(torch.zeros(n_out))

    def forward(self, x):
        return nn.functional.linear(x, self.weight, self.bias)


def _dense_order(name):
    """layer0 < layer1 < … < layer10; fc before out."""
    m = re.fullmatch(r"layer(\d+)", name)
    return (0, int(m.group(1))) if m else (1, {"fc": 0, "out": 1}.get(name, 2))


def _chain(shapes, prefix, noisy):
    """The dense layers whose weights sit under `prefix` (e.g. `value.`), in order."""
    names = sorted({k[len(prefix):].split(".")[0] for k in shapes
                    if k.startswith(prefix) and k.endswith(".weight") and k[len(prefix):].count(".") == 1
                    and not k[len(prefix):].startswith("conv") and not k.endswith("_norm.weight")},
                   key=_dense_order)
    layers = nn.ModuleDict()
    for name in names:
        out_dim, in_dim = shapes[f"{prefix}{name}.weight"]
        layers[name] = NoisyLinear(in_dim, out_dim) if noisy else nn.Linear(in_dim, out_dim)
    return layers


def _run(layers, h, relu_last):
    items = list(layers.values())
    for i, layer in enumerate(items):
        h = layer(h)
        if relu_last or i + 1 < len(items):
            h = torch.relu(h)
    return h


class TrainerQNet(nn.Module):
    """Conv layers (pixel input) or none, shared dense layers, then one head or dueling streams."""

    def __init__(self, arch, shapes):
        super().__init__()
        self.arch = arch
        self.n_actions = arch["n_actions"]
        self.atoms = arch["atoms"]
        noisy = arch["noisy"]
        self.frames = arch["input"]["kind"] == "frames"
        if self.frames:
            inp = arch["input"]
            self.stack = inp["stack"]
            # Exports before frame_width gave one side, "size".
            self.height = inp.get("height", inp.get("size"))
            self.width = inp.get("width", self.height)
            # Grey levels are divided by 255; MinAtar's 0/1 planes (scale 1) are not.
            self.scale = inp.get("scale", 255.0)
            strides = arch["input"]["conv_strides"]
            for i, stride in enumerate(strides):
                out_c, in_c, k, _ = shapes[f"conv{i}.weight"]
                self.add_module(f"conv{i}", nn.Conv2d(in_c, out_c, k, stride=stride))
                if f"conv{i}_norm.weight" in shapes:  # layer_norm: over the channels at each position
                    self.add_module(f"conv{i}_norm", nn.LayerNorm(out_c, eps=1e-5))
            self.n_conv = len(strides)
        self.dueling = any(k.startswith("value.") for k in shapes)
        # Without streams every dense layer is one chain; with them, the
        # layers outside `value.`/`advantage.` are shared.
        self.trunk = _chain(shapes, "", noisy)
        for name, layer in self.trunk.items():
            self.add_module(name, layer)
            if f"{name}_norm.weight" in shapes:  # layer_norm: after the linear layer, before its ReLU
                self.add_module(f"{name}_norm", nn.LayerNorm(shapes[f"{name}_norm.weight"][0], eps=1e-5))
        if self.dueling:
            self.value = _chain(shapes, "value.", noisy)
            self.advantage = _chain(shapes, "advantage.", noisy)
        lo, hi = arch["support"]
        self.register_buffer("support", torch.linspace(lo, hi, self.atoms), persistent=False)
        del self._modules["trunk"]

    def _trunk_names(self):
        return sorted((n for n in self._modules if re.fullmatch(r"layer\d+|fc|out", n)), key=_dense_order)

    def logits(self, obs):
        h = obs.float()
        if self.frames:
            h = (h / self.scale).view(-1, self.stack, self.height, self.width)
            for i in range(self.n_conv):
                h = getattr(self, f"conv{i}")(h)
                norm = getattr(self, f"conv{i}_norm", None)
                if norm is not None:
                    h = norm(h.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)
                h = torch.relu(h)
            h = h.flatten(1)
        trunk = self._trunk_names()
        for i, name in enumerate(trunk):
            h = getattr(self, name)(h)
            norm = getattr(self, f"{name}_norm", None)
            if norm is not None:
                h = norm(h)
            if self.dueling or i + 1 < len(trunk):
                h = torch.relu(h)
        if not self.dueling:
            return h.view(-1, self.n_actions, self.atoms)
        v = _run(self.value, h, False).view(-1, 1, self.atoms)
        a = _run(self.advantage, h, False).view(-1, self.n_actions, self.atoms)
        return v + a - a.mean(dim=1, keepdim=True)

    def forward(self, obs):
        """Q-values [B, n_actions]: the head's values, or C51's mean return."""
        logits = self.logits(obs)
        if self.atoms == 1:
            return logits.squeeze(2)
        return (logits.softmax(2) * self.support).sum(2)

    @torch.no_grad()
    def act(self, obs):
        """Greedy actions (the first of equal Q-values, as trainer takes them)."""
        return self.forward(torch.as_tensor(obs)).argmax(dim=1)


def load(folder):
    """The network of an export folder, weights loaded, in eval mode."""
    folder = Path(folder)
    arch = json.loads((folder / "architecture.json").read_text())
    if arch.get("format") != "trainer-qnet-1":
        raise ValueError(f"{folder}/architecture.json: format {arch.get('format')!r}, expected 'trainer-qnet-1'")
    tensors = read_safetensors(folder / "model.safetensors")
    net = TrainerQNet(arch, {k: list(v.shape) for k, v in tensors.items()})
    net.load_state_dict(tensors, strict=True)
    return net.eval()


if __name__ == "__main__":
    import sys

    print(load(sys.argv[1] if len(sys.argv) > 1 else "."))
