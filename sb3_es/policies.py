"""Policies evolved by the Evolution Strategies: a linear map (the paper's) or a small MLP.

Both are SB3 ``BasePolicy`` objects (``predict``, ``save``/``load``, ``obs_to_tensor``,
``set_training_mode`` work as for any SB3 policy) and add a *batched numpy forward*:
given one weight vector per VecEnv slot, compute every slot's action in one product, which is
what keeps ES training close to raw environment speed.

Actions: argmax of the outputs (plus the space's ``start``) for ``Discrete``; ``tanh`` scaled to the
bounds for ``Box`` (the paper's "Network Architecture" section), rounded to the nearest integer for
an integer ``Box`` (always inside the bounds, of the space's dtype). With ``squash_output=False`` a ``Box``
action is the output itself (scaled by the half-range around the centre of the bounds, the identity for bounds
[-1, 1]) clipped to the bounds: what the paper's code does on BipedalWalker-v3 (identity output, the env clips).
Note that sb3-contrib's ARS ``LinearPolicy`` has the same argument with the other default (``False``).
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn

SUPPORTED_SPACES = (
    "observation space: Box of shape (d1, ...) with d1 * ... >= 1; "
    "action space: Box (finite bounds, float or integer dtype, at least one element) or Discrete"
)

#: numpy twins of the torch activations allowed in ``activation_fn``
_NUMPY_ACTIVATIONS = {nn.Tanh: np.tanh, nn.ReLU: lambda x: np.maximum(x, 0.0), nn.Identity: lambda x: x}


def check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
    """Raise a ValueError naming the unsupported space and what is supported.

    Refused: non-Box observations, scalar (shape ``()``) or empty observation spaces, empty or
    unbounded Box actions, Box actions of a non-numeric dtype, action spaces other than Box/Discrete.

    :param observation_space: the env's observation space
    :param action_space: the env's action space
    """
    if not isinstance(observation_space, spaces.Box):
        raise ValueError(f"Unsupported observation space {observation_space!r}; supported: {SUPPORTED_SPACES}")
    if observation_space.shape == ():
        raise ValueError(
            f"Unsupported observation space {observation_space!r}: a scalar (shape ()); wrap the env in "
            "gymnasium.wrappers.ReshapeObservation(env, (1,)) to give it shape (1,)"
        )
    if observation_space.shape is not None and 0 in observation_space.shape:
        raise ValueError(
            f"Unsupported observation space {observation_space!r}: it has no elements (shape {observation_space.shape})"
        )
    if isinstance(action_space, spaces.Box):
        if 0 in action_space.shape:
            raise ValueError(f"Unsupported action space {action_space!r}: it has no elements (shape {action_space.shape})")
        if not (np.issubdtype(action_space.dtype, np.floating) or np.issubdtype(action_space.dtype, np.integer)):
            raise ValueError(f"Unsupported action space {action_space!r}: dtype must be a float or integer type")
        if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
            raise ValueError(f"Unsupported action space {action_space!r} (unbounded); supported: {SUPPORTED_SPACES}")
    elif not isinstance(action_space, spaces.Discrete):
        raise ValueError(f"Unsupported action space {action_space!r}; supported: {SUPPORTED_SPACES}")


class LinearPolicy(BasePolicy):
    """Linear policy (no hidden layer, no bias by default), as in the paper; ``net_arch`` adds hidden layers.

    Parameter count with the defaults is ``features_dim * n_outputs`` (CartPole-v1: 4 x 2 = 8;
    Humanoid-v4: 376 x 17 = 6392), matching the paper's appendix table of trainable weights.

    :param observation_space: observation space (Box)
    :param action_space: action space (Box with finite bounds, or Discrete)
    :param net_arch: sizes of hidden layers; ``None`` or ``[]`` gives the linear policy
    :param activation_fn: activation of hidden layers (``nn.Tanh``, ``nn.ReLU`` or ``nn.Identity``)
    :param bias: add a bias to every layer
    :param features_extractor_class: features extractor; it must have no trainable parameters
        (``FlattenExtractor`` by default)
    :param features_extractor_kwargs: keyword arguments for the features extractor
    :param normalize_images: divide image observations by 255
    :param squash_output: ``Box`` actions: ``True`` (default, the paper's networks) squashes the output into the
        bounds with tanh; ``False`` clips the (scaled) output to the bounds instead, as the paper's code does on
        BipedalWalker-v3 and as sb3-contrib's ARS ``LinearPolicy`` (same name, no squashing) does. No effect on
        ``Discrete`` actions.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        bias: bool = False,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        squash_output: bool = True,
    ) -> None:
        check_spaces(observation_space, action_space)
        if not isinstance(squash_output, bool):
            raise TypeError(f"squash_output must be a bool (True: tanh into the bounds, False: clip), got {squash_output!r}")
        if activation_fn not in _NUMPY_ACTIVATIONS:
            allowed = ", ".join(f"nn.{cls.__name__}" for cls in _NUMPY_ACTIVATIONS)
            raise ValueError(f"activation_fn must be one of {allowed}, got {activation_fn!r}")
        net_arch = list(net_arch or [])
        if any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in net_arch):
            raise ValueError(f"net_arch must be a list of positive ints (hidden layer sizes), got {net_arch!r}")
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            squash_output=False,  # SB3's flag means "unscale from [-1, 1]": the actions here are in the bounds already
        )
        self._tanh_output = squash_output
        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.bias = bias
        self.features_extractor = self.make_features_extractor()
        if any(True for _ in self.features_extractor.parameters()):
            raise ValueError("features_extractor_class must have no trainable parameters (ES evolves the action net only)")
        self.features_dim = self.features_extractor.features_dim
        self._discrete = isinstance(action_space, spaces.Discrete)
        self.n_outputs = int(action_space.n) if self._discrete else int(np.prod(action_space.shape))
        #: added to the argmax (Discrete(n, start)); None when the start is 0
        self._action_start = int(action_space.start) if self._discrete and action_space.start != 0 else None
        #: dtype of an integer Box action space (actions are rounded to it), else None
        integer = not self._discrete and np.issubdtype(action_space.dtype, np.integer)
        self._integer_dtype = action_space.dtype if integer else None

        sizes = [self.features_dim, *net_arch, self.n_outputs]
        layers: list[nn.Module] = []
        for i, (n_in, n_out) in enumerate(itertools.pairwise(sizes)):
            layers.append(nn.Linear(n_in, n_out, bias=bias))
            if i < len(sizes) - 2:
                layers.append(activation_fn())
        self.action_net = nn.Sequential(*layers)
        for p in self.action_net.parameters():  # m0 = 0, the paper's initial mean
            nn.init.zeros_(p)
        self.action_net.requires_grad_(False)

        self._layer_shapes = list(itertools.pairwise(sizes))
        self.n_params = sum(o * i + (o if bias else 0) for i, o in self._layer_shapes)
        self._np_activation = _NUMPY_ACTIVATIONS[activation_fn]
        self._fast_features = features_extractor_class is FlattenExtractor
        self._scale_images = normalize_images and is_image_space(observation_space)
        if not self._discrete:
            low, high = action_space.low.astype(np.float64), action_space.high.astype(np.float64)
            self._action_center = ((high + low) / 2).reshape(-1)
            self._action_half_range = ((high - low) / 2).reshape(-1)
            self._action_low, self._action_high = low.reshape(-1), high.reshape(-1)
            self._th_center = th.as_tensor(self._action_center, dtype=th.float32)
            self._th_half_range = th.as_tensor(self._action_half_range, dtype=th.float32)
            self._th_low = th.as_tensor(self._action_low, dtype=th.float32)
            self._th_high = th.as_tensor(self._action_high, dtype=th.float32)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            bias=self.bias,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
            squash_output=self._tanh_output,
        )
        return data

    # ------------------------------------------------------------------ torch path (predict, SB3 utilities)
    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        """Actions for a batch of observations (torch path, as ``predict`` computes them).

        :param obs: batch of observations (a tensor, as from ``obs_to_tensor``)
        :param deterministic: ignored: the policy is deterministic
        :return: the actions, of shape ``(batch,)`` for Discrete, ``(batch, *action_shape)`` for Box
        """
        return self._predict(obs, deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        features = self.extract_features(observation, self.features_extractor).to(th.float32)
        out = self.action_net(features)
        if self._discrete:
            index = out.argmax(dim=1)
            return index if self._action_start is None else index + self._action_start
        device = out.device
        if self._tanh_output:
            action = self._th_center.to(device) + th.tanh(out) * self._th_half_range.to(device)
        else:
            action = th.clamp(self._th_center.to(device) + out * self._th_half_range.to(device),
                              self._th_low.to(device), self._th_high.to(device))  # fmt: skip
        if self._integer_dtype is not None:  # inside the (integer) bounds: rounding stays inside
            action = th.round(action).to(th.from_numpy(np.zeros(0, dtype=self._integer_dtype)).dtype)
        return action.reshape(-1, *self.action_space.shape)

    # ------------------------------------------------------------------ flat parameter vector (what the ES optimizes)
    def get_flat_parameters(self) -> np.ndarray:
        """The evolved parameters as one float64 vector (layer by layer: weight row-major, then bias)."""
        return th.nn.utils.parameters_to_vector(self.action_net.parameters()).detach().cpu().double().numpy()

    def set_flat_parameters(self, vector: np.ndarray) -> None:
        """Load a flat parameter vector of length ``n_params`` into the torch network.

        :param vector: the parameters in the order of :meth:`get_flat_parameters`, shape ``(n_params,)``
        """
        vector = np.asarray(vector, dtype=np.float64)
        if vector.shape != (self.n_params,):
            raise ValueError(f"parameter vector must have shape ({self.n_params},), got {vector.shape}")
        param = next(self.action_net.parameters())
        th.nn.utils.vector_to_parameters(
            th.as_tensor(vector, dtype=param.dtype, device=param.device), self.action_net.parameters()
        )

    # ------------------------------------------------------------------ batched numpy forward
    def layer_views(self, flat: np.ndarray) -> list[tuple[np.ndarray, np.ndarray | None]]:
        """Views of a (k, n_params) C-contiguous array as per-layer (W (k, out, in), b (k, out) | None).

        The views share memory with ``flat``: writing a row of ``flat`` changes that slot's layers.

        :param flat: (k, n_params) C-contiguous array, one flat parameter vector per row (per slot)
        :return: per layer, the (W, b) views (b None without ``bias``), input layer first
        """
        if flat.ndim != 2 or flat.shape[1] != self.n_params or not flat.flags.c_contiguous:
            raise ValueError(f"flat weights must be a C-contiguous (k, {self.n_params}) array, got {flat.shape}")
        k, views, offset = flat.shape[0], [], 0
        for n_in, n_out in self._layer_shapes:
            w = flat[:, offset : offset + n_out * n_in].reshape(k, n_out, n_in)
            offset += n_out * n_in
            b = None
            if self.bias:
                b = flat[:, offset : offset + n_out]
                offset += n_out
            views.append((w, b))
        return views

    def batch_features(self, obs: np.ndarray) -> np.ndarray:
        """Features (k, features_dim) of a batch of observations, as float64 numpy.

        :param obs: batch of k observations (numpy, as the VecEnv gives them)
        """
        if self._fast_features:
            feats = np.asarray(obs, dtype=np.float64).reshape(len(obs), -1)
            return feats / 255.0 if self._scale_images else feats
        with th.no_grad():
            tensor, _ = self.obs_to_tensor(obs)
            return self.extract_features(tensor, self.features_extractor).double().cpu().numpy()

    def batch_actions(self, layers: list[tuple[np.ndarray, np.ndarray | None]], obs: np.ndarray) -> np.ndarray:
        """Actions of k policies (one per row of ``layers``) for k observations, in one batched product.

        :param layers: from :meth:`layer_views`
        :param obs: batch of k observations
        :return: actions ``(k,)`` for Discrete, ``(k, *action_shape)`` for Box
        """
        h = self.batch_features(obs)
        last = len(layers) - 1
        for i, (w, b) in enumerate(layers):
            h = np.matmul(w, h[:, :, None])[:, :, 0]
            if b is not None:
                h += b
            if i < last:
                h = self._np_activation(h)
        if self._discrete:
            return h.argmax(axis=1) if self._action_start is None else h.argmax(axis=1) + self._action_start
        if self._tanh_output:
            flat = self._action_center + np.tanh(h) * self._action_half_range
        else:
            flat = np.clip(self._action_center + h * self._action_half_range, self._action_low, self._action_high)
        actions = flat.reshape(len(h), *self.action_space.shape)
        if self._integer_dtype is not None:
            return np.rint(actions).astype(self._integer_dtype)
        return actions


class MlpPolicy(LinearPolicy):
    """MLP policy evolved by the same strategies: hidden layers ``net_arch`` (default [32, 32]), tanh, with bias.

    :param observation_space: observation space (Box)
    :param action_space: action space (Box with finite bounds, or Discrete)
    :param net_arch: hidden layer sizes
    :param activation_fn: activation of hidden layers
    :param bias: add a bias to every layer
    :param features_extractor_class: parameter-free features extractor
    :param features_extractor_kwargs: keyword arguments for the features extractor
    :param normalize_images: divide image observations by 255
    :param squash_output: ``Box`` actions: tanh into the bounds (True) or clipped to them (False)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        bias: bool = True,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        squash_output: bool = True,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            net_arch=[32, 32] if net_arch is None else net_arch,
            activation_fn=activation_fn,
            bias=bias,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            squash_output=squash_output,
        )
