"""A counter-based random number generator with one independent stream per env copy.

Why not ``numpy.random.Generator``: the batched core must give each copy exactly the stream that a
single env seeded with the same seed would see (docs/design.md, "Rows and teams"), and draw for all copies with
one array operation — a list of generators would need a Python loop over copies in every step.
Here every draw is a pure function of ``(seed[copy], counter[copy], index)``, hashed with the
SplitMix64 finaliser, so any subset of copies draws at once and a copy's stream does not depend on
how many other copies exist.

Gaussian noise is the hot path (radar noise for every observer/target pair, every step), so
``normal`` reads a contiguous block of a fixed table of standard normals at a hashed offset — one hash
per copy instead of one per number, the trick of evolution-strategies noise tables. The blocks of
different steps and copies start at independent random offsets; that is ample for sensor noise.
"""

from __future__ import annotations

import math

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_STREAM = np.uint64(0xD1B54A32D192ED03)
_TWO_PI = 2.0 * np.pi
_INV_2_32 = 1.0 / 4294967296.0
_TABLE_SIZE = 1 << 21
_NOISE_TABLE: np.ndarray | None = None
_MAX_BLOCK = _TABLE_SIZE // 4


def _noise_table() -> np.ndarray:
    """The shared table of standard normals (float32, made once, same on every machine)."""
    global _NOISE_TABLE
    if _NOISE_TABLE is None:
        _NOISE_TABLE = np.random.Generator(np.random.PCG64(20211212)).standard_normal(_TABLE_SIZE, np.float32)
    return _NOISE_TABLE


def _mix(z: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser, in place on a fresh uint64 array."""
    z ^= z >> np.uint64(30)
    z *= _MIX1
    z ^= z >> np.uint64(27)
    z *= _MIX2
    z ^= z >> np.uint64(31)
    return z


def seed_to_key(seed: int) -> np.uint64:
    """Map any Python int seed to a 64-bit stream key."""
    return _mix(np.array([int(seed) % (1 << 64)], dtype=np.uint64))[0]


class BatchedRandom:
    """Independent random streams for ``n`` copies.

    Each call draws one *block* per selected copy and advances those copies' counters by one.

    Shapes:
        - ``uniform(shape, rows)``: ``(len(rows), *shape)`` float64 in ``[0, 1)``
        - ``normal(shape, rows)``: ``(len(rows), *shape)`` float32, standard normal
    """

    def __init__(self, n: int) -> None:
        self.keys = np.zeros(n, dtype=np.uint64)
        self.counters = np.zeros(n, dtype=np.uint64)
        self._windows: dict[int, np.ndarray] = {}
        self._offsets: dict[int, np.ndarray] = {}  # per number of words: the word offsets, made once

    def seed(self, seeds: np.ndarray | list[int], rows: np.ndarray | None = None) -> None:
        """Restart the streams of ``rows`` (all copies if None) from the given integer seeds."""
        rows = np.arange(len(self.keys)) if rows is None else np.asarray(rows)
        self.keys[rows] = [seed_to_key(s) for s in np.asarray(seeds).reshape(-1)]
        self.counters[rows] = 0

    def _bits(self, n_words: int, rows: np.ndarray | None) -> np.ndarray:
        """``(len(rows), n_words)`` uint64 random words; advances the rows' counters."""
        keys = self.keys if rows is None else self.keys[rows]
        counters = self.counters if rows is None else self.counters[rows]
        # A distinct 64-bit input per (copy, call, word); SplitMix64 turns it into well-mixed bits.
        base = keys ^ (counters * _STREAM)
        offsets = self._offsets.get(n_words)
        if offsets is None:
            offsets = self._offsets[n_words] = np.arange(1, n_words + 1, dtype=np.uint64) * _GOLDEN
        z = base[:, None] + offsets
        if rows is None:
            self.counters += np.uint64(1)
        else:
            self.counters[rows] += np.uint64(1)
        return _mix(z)

    @staticmethod
    def _to_uniform(words: np.ndarray, size: int) -> np.ndarray:
        """``(..., n_words)`` words to ``(..., size)`` float64 uniforms: two 32-bit halves per word."""
        u = np.empty((*words.shape[:-1], 2 * words.shape[-1]), dtype=np.float64)
        u[..., 0::2] = words & np.uint64(0xFFFFFFFF)
        u[..., 1::2] = words >> np.uint64(32)
        u = u[..., :size]
        u *= _INV_2_32
        return u

    def uniform(self, shape: tuple[int, ...], rows: np.ndarray | None = None) -> np.ndarray:
        size = math.prod(shape)
        words = self._bits((size + 1) // 2, rows)
        return self._to_uniform(words, size).reshape((len(words), *shape))

    def uniform_words(self, rows: np.ndarray, calls: np.ndarray | int, words: np.ndarray) -> np.ndarray:
        """Single words of future ``uniform`` calls, without advancing: the two uniforms of word ``words``
        of the call at counter ``counters[rows] + calls``.

        ``uniform(shape)`` puts word ``w``'s low half at flat index ``2 w`` of a copy's draw and its high
        half at ``2 w + 1``, so this is any pair ``(2 w, 2 w + 1)`` of a later call's draw. A draw is a pure
        function of (key, counter, word), so rejection sampling can compute just the candidates it needs,
        for every copy at once, and :meth:`advance` each copy by the calls it used.

        Args:
            rows, calls, words: broadcastable integer arrays (``calls`` counts from the copy's counter).

        Returns:
            ``(*broadcast shape, 2)`` float64 in ``[0, 1)``.
        """
        counters = self.counters[rows] + np.asarray(calls, dtype=np.uint64)
        z = (self.keys[rows] ^ (counters * _STREAM)) + (np.asarray(words, dtype=np.uint64) + np.uint64(1)) * _GOLDEN
        return self._to_uniform(_mix(z)[..., None], 2)

    def advance(self, rows: np.ndarray, n_calls: np.ndarray | int) -> None:
        """Advance the counters of ``rows`` by ``n_calls`` (per copy, or one for all) draws."""
        self.counters[rows] += np.asarray(n_calls, dtype=np.uint64)

    def normal(self, shape: tuple[int, ...], rows: np.ndarray | None = None) -> np.ndarray:
        size = math.prod(shape)
        # Blocks larger than a quarter of the table (huge teams) are read as several chunks, each at its
        # own hashed offset; smaller blocks, every game size in practice, are one chunk.
        n_chunks = -(-size // _MAX_BLOCK)
        width = size if n_chunks == 1 else _MAX_BLOCK
        windows = self._windows.get(width)
        if windows is None:
            # Rows of a sliding-window view are contiguous table slices: gathering them copies whole
            # blocks, far cheaper than an element-wise fancy index.
            windows = self._windows[width] = np.lib.stride_tricks.sliding_window_view(_noise_table(), width)
        start = self._bits(n_chunks, rows) % np.uint64(len(windows))
        if n_chunks == 1:
            return windows[start[:, 0].astype(np.intp)].reshape((len(start), *shape))
        blocks = windows[start.astype(np.intp)].reshape(len(start), -1)[:, :size]
        return blocks.reshape((len(start), *shape))

    def __getstate__(self) -> dict:
        # The window views alias the shared noise table; pickled, each would expand to gigabytes.
        return {"keys": self.keys, "counters": self.counters}

    def __setstate__(self, state: dict) -> None:
        self.keys, self.counters = state["keys"], state["counters"]
        self._windows, self._offsets = {}, {}
