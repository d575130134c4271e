"""The composite wind: `WindSum`, named layers summed, each with its own random stream."""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping, Sequence

import numpy as np

from sim_bridge.wind.protocol import WindModel, _frozen


class WindSum:
    """Sum of named wind layers with independent random streams.

    On ``reset(rng)`` each layer gets its own Generator seeded from
    ``SeedSequence(base.entropy, spawn_key=base.spawn_key + (crc32(name),))``, where ``base``
    is one child spawned from ``rng``'s seed sequence (so ``rng``'s own stream is not
    consumed and each reset gives fresh streams). A layer's stream depends only on the seed
    and its name: adding, removing or reordering other layers leaves it unchanged.

    Parameters
    ----------
    layers : mapping of name to WindModel, or sequence of WindModel
        A sequence is named ``"<ClassName>[i]"`` with i counted per class.
    """

    def __init__(self, layers: Mapping[str, WindModel] | Sequence[WindModel] = ()) -> None:
        if isinstance(layers, Mapping):
            named = dict(layers)
        else:
            named = {}
            counts: dict[str, int] = {}
            for layer in layers:
                cls = type(layer).__name__
                i = counts.get(cls, 0)
                counts[cls] = i + 1
                named[f"{cls}[{i}]"] = layer
        self.layers: dict[str, WindModel] = named
        self._list = tuple(named.values())
        self._zero = _frozen(np.zeros(3))
        # The layer outputs the cached sum was made of and the sum; reused while every layer
        # hands back the same (identical object) read-only array.
        self._parts: list[np.ndarray] = []
        self._sum = self._zero
        # Per layer, its ``hold_until_s`` after its last call (`WindModel`): before then the
        # call is skipped (it would return parts[i] again). The sum itself holds until the
        # earliest of them (only while it is cached).
        self._until = [-math.inf] * len(self._list)
        self._sum_until = -math.inf

    def reset(self, rng: np.random.Generator) -> None:
        """Reset every layer with its own child generator derived from ``rng``."""
        self._parts = []
        self._until = [-math.inf] * len(self._list)
        self._sum_until = -math.inf
        bitgen = rng.bit_generator
        seed_seq = getattr(bitgen, "seed_seq", None)
        if isinstance(seed_seq, np.random.SeedSequence):
            base = seed_seq.spawn(1)[0]
        else:  # a bit generator without a SeedSequence: derive one from its stream
            base = np.random.SeedSequence(int(rng.integers(2**63)))
        for name, layer in self.layers.items():
            child = np.random.SeedSequence(
                base.entropy,
                spawn_key=(*base.spawn_key, zlib.crc32(name.encode())),
                pool_size=base.pool_size,
            )
            layer.reset(np.random.Generator(type(bitgen)(child)))

    def wind_ned(self, t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray) -> np.ndarray:
        """Sum of the layers' wind velocities in NED (m/s)."""
        if t_s < self._sum_until:  # every layer holds: the cached sum stands
            return self._sum
        layers = self._list
        if not layers:
            return self._zero
        if len(layers) == 1:
            return layers[0].wind_ned(t_s, pos_ned, vel_ned)
        old = self._parts
        until = self._until
        if old:
            # Skip the layers that promised to hold (see `WindModel`): same array again.
            parts = list(old)
            for i, layer in enumerate(layers):
                if not t_s < until[i]:
                    parts[i] = layer.wind_ned(t_s, pos_ned, vel_ned)
                    until[i] = getattr(layer, "hold_until_s", -math.inf)
        else:
            parts = [layer.wind_ned(t_s, pos_ned, vel_ned) for layer in layers]
            self._until = until = [getattr(la, "hold_until_s", -math.inf) for la in layers]
        # Layers hold their value between samples (Dryden at its dt, a gust outside its
        # window) and return the same read-only array meanwhile: then so does the sum. A
        # writeable part may change in place, so its sum is never reused.
        if old:
            for a, b in zip(parts, old, strict=True):
                if a is not b:
                    break
            else:
                self._sum_until = min(until)
                return self._sum
        acc = parts[0]
        reuse = not acc.flags.writeable
        for part in parts[1:]:
            acc = acc + part
            reuse = reuse and not part.flags.writeable
        if not reuse:
            self._parts = []
            self._sum_until = -math.inf
            return acc
        self._parts = parts
        self._sum = _frozen(acc)
        self._sum_until = min(until)
        return acc
