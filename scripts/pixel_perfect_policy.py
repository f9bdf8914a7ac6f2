"""A policy exported by `pixel-perfect export`, in Python: its preprocessing, its network in
PyTorch, and the same forward pass in NumPy alone.

    from pixel_perfect_policy import load_config, PongPolicy, Observer
    config = load_config("agent/")               # agent/config.json
    policy = PongPolicy.from_folder("agent/")    # agent/model.safetensors, strict names
    observer = Observer(config)
    x = observer.reset(first_rgb_frame)          # then observer.step(rgb, action) after each step
    probabilities = policy.probabilities(x)      # output i is ALE action config["ale_actions"][i]

Only the paper's network (`"network": "mlp"`) is built here: fc1, ReLU, fc2, softmax, on the
paper's 80 x 80 preprocessed frame (and, for the difference observations, what changed since
the last step; for "frame-difference-and-action", the agent's previous action too).
"""

import json
import os

import numpy as np

SIDE = 80
INPUTS = SIDE * SIDE
CROP_TOP = 35
BACKGROUND_REDS = (144, 109)
ALE_ACTIONS = 18
NOOP = 0


def load_config(folder):
    with open(os.path.join(folder, "config.json")) as f:
        config = json.load(f)
    if config.get("format") != "pixel-perfect-policy":
        raise ValueError(f"{folder}/config.json is not an exported policy's config")
    return config


def preprocess(rgb):
    """The paper's preprocessing of a 210 x 160 x 3 frame: crop rows 35..195, every second row
    and column, the red channel; the two background reds become 0, anything else non-zero 1.
    Returns the 6,400 inputs as float32 0/1, row-major."""
    red = np.asarray(rgb)[CROP_TOP : CROP_TOP + 2 * SIDE : 2, ::2, 0]
    on = (red != 0) & (red != BACKGROUND_REDS[0]) & (red != BACKGROUND_REDS[1])
    return on.reshape(-1).astype(np.float32)


class Observer:
    """Turns the frames of an episode into the observations the network was trained on."""

    def __init__(self, config):
        self.kind = config["observation"]
        if self.kind == "atari":
            raise ValueError("the convolutional network's observation is not built here")
        self.ale_actions = config["ale_actions"]
        self.previous = None

    def reset(self, rgb):
        frame = preprocess(rgb)
        self.previous = frame
        # An episode's first difference is empty: nothing has moved yet; its previous action
        # a NOOP.
        return self._observation(frame, np.zeros(2 * INPUTS, dtype=np.float32), NOOP)

    def step(self, rgb, action=None):
        """The observation after a step; `action` is the network's output the step played
        (needed by the "frame-difference-and-action" observation only)."""
        frame = preprocess(rgb)
        appeared = frame * (1.0 - self.previous)
        vanished = self.previous * (1.0 - frame)
        self.previous = frame
        ale_action = None if action is None else self.ale_actions[action]
        return self._observation(frame, np.concatenate([appeared, vanished]), ale_action)

    def _observation(self, frame, difference, ale_action):
        if self.kind == "frame":
            return frame
        if self.kind == "difference":
            return difference
        if self.kind == "frame-and-difference":
            return np.concatenate([frame, difference])
        if self.kind == "frame-difference-and-action":
            if ale_action is None:
                raise ValueError("this observation needs the step's action: step(rgb, action)")
            chosen = np.zeros(ALE_ACTIONS, dtype=np.float32)
            chosen[ale_action] = 1.0
            return np.concatenate([frame, difference, chosen])
        raise ValueError(f"unknown observation {self.kind!r}")


def numpy_probabilities(tensors, x):
    """The network's action probabilities for observation `x`, in NumPy alone, from the
    state dict's arrays (`safetensors.numpy.load_file`)."""
    hidden = np.maximum(tensors["fc1.weight"] @ x + tensors["fc1.bias"], 0.0)
    logits = tensors["fc2.weight"] @ hidden + tensors["fc2.bias"]
    e = np.exp(logits - logits.max())
    return e / e.sum()


def _torch_module():
    import torch
    from torch import nn

    class PongPolicy(nn.Module):
        """The paper's network, `fc1` and `fc2`, with the value head `critic` (after its own
        `critic_fc1` where it has one) of an actor-critic agent."""

        def __init__(self, config):
            super().__init__()
            inputs = config["observation_shape"][0]
            hidden = config["hidden_size"]
            self.fc1 = nn.Linear(inputs, hidden)
            self.fc2 = nn.Linear(hidden, len(config["ale_actions"]))
            head = config["value_head"]
            if head == "own":
                self.critic_fc1 = nn.Linear(inputs, config["value_hidden_size"])
                self.critic = nn.Linear(config["value_hidden_size"], 1)
            elif head == "shared":
                self.critic = nn.Linear(hidden, 1)
            self.value_head = head

        @classmethod
        def from_folder(cls, folder):
            from safetensors.torch import load_file

            config = load_config(folder)
            policy = cls(config)
            state = load_file(os.path.join(folder, "model.safetensors"))
            policy.load_state_dict({k: v.float() for k, v in state.items()}, strict=True)
            return policy.eval()

        def forward(self, x):
            hidden = torch.relu(self.fc1(x))
            return self.fc2(hidden)

        def value(self, x):
            if self.value_head == "own":
                return self.critic(torch.relu(self.critic_fc1(x)))
            return self.critic(torch.relu(self.fc1(x)))

        @torch.no_grad()
        def probabilities(self, x):
            x = torch.as_tensor(np.asarray(x, dtype=np.float32))
            return torch.softmax(self(x), dim=-1).numpy()

    return PongPolicy


def __getattr__(name):
    # PyTorch is imported only by those who ask for the module, so that the NumPy parts work
    # without it.
    if name == "PongPolicy":
        return _torch_module()
    raise AttributeError(name)
