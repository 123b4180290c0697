"""Perceptual hashes of frames and nearest neighbours among them (the audit's numpy core).

A frame's hash: its JPEG decoded straight to greyscale at a reduced size (libjpeg scales the
DCT blocks while decoding, ``cv2.IMREAD_REDUCED_GRAYSCALE_{2,4,8}``, the largest reduction
that keeps the short side at least ``SIDE`` pixels, so hashing a 640x480 frame decodes 80x60),
resized to 32x32 (area), its 2-D DCT, the 8x8 lowest-frequency coefficients after the first
row and column (frequencies 1..8 in each direction), one bit each: above their median (the
64-bit DCT "pHash", minus the DC row and column: those carry the brightness and the sky/ground
gradient every outdoor frame shares; on the synthetic corpus dropping them raised the
smallest distance between frames of different places from 6 to 8 bits at unchanged
same-place distances). Two frames of one place from nearby poses differ in a few bits; frames
of different places in about half of them.

A frame whose reduced decode is flat (standard deviation below ``FLAT_STD`` grey levels: a
covered lens, a black frame) has no usable hash: it is counted, never matched.

Nearest neighbours by Hamming distance: exact, blocked XOR + popcount over uint64 codes
(``np.bitwise_count``, numpy >= 2; a byte table otherwise). Each block of queries against each
block of the base is one vectorised pass, and numpy releases the GIL, so blocks run on threads.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

SIDE = 32          # hash input is SIDE x SIDE
LOW = 8            # LOW x LOW DCT coefficients -> 64 bits
FLAT_STD = 2.0     # grey levels: below this a frame is flat (no hash)
_REDUCED = ((8, cv2.IMREAD_REDUCED_GRAYSCALE_8), (4, cv2.IMREAD_REDUCED_GRAYSCALE_4),
            (2, cv2.IMREAD_REDUCED_GRAYSCALE_2), (1, cv2.IMREAD_GRAYSCALE))
_POP8 = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)


def reduce_flag(width: int, height: int) -> int:
    """The cv2.imread flag of the largest reduction keeping the short side >= SIDE."""
    for factor, flag in _REDUCED:
        if min(width, height) // factor >= SIDE:
            return flag
    return cv2.IMREAD_GRAYSCALE


def _dct_matrix(n: int) -> NDArray[np.float32]:
    k = np.arange(n)[:, None]
    m = np.cos(np.pi * (2 * np.arange(n)[None, :] + 1) * k / (2 * n)) * np.sqrt(2.0 / n)
    m[0] /= np.sqrt(2.0)
    return m.astype(np.float32)


_D = _dct_matrix(SIDE)[1:LOW + 1]                     # only the rows the hash uses


def hash_small(small: NDArray[np.uint8]) -> tuple[NDArray[np.uint64], NDArray[np.bool_]]:
    """Hashes of (N, SIDE, SIDE) greyscale images, and which of them are flat."""
    x = small.astype(np.float32)
    coef = np.einsum("ij,njk,lk->nil", _D, x, _D, optimize=True).reshape(len(x), LOW * LOW)
    bits = coef > np.median(coef, axis=1, keepdims=True)
    packed = np.packbits(bits, axis=1)                # (N, 8) bytes, first bit most significant
    codes = packed.view(">u8").reshape(-1).astype(np.uint64)
    flat = x.reshape(len(x), -1).std(axis=1) < FLAT_STD
    return codes, flat


@dataclass(frozen=True)
class FrameHashes:
    """Per frame: byte digest (16 bytes), perceptual hash (where ``hashed``), flat, readable."""

    digest: NDArray[np.void]
    code: NDArray[np.uint64]
    hashed: NDArray[np.bool_]
    flat: NDArray[np.bool_]
    ok: NDArray[np.bool_]


def _hash_chunk(paths: Sequence[Path], flag: Sequence[int],
                decode: Sequence[bool]) -> tuple[list[bytes], NDArray[np.uint8],
                                                 NDArray[np.bool_]]:
    digests, small = [], np.zeros((len(paths), SIDE, SIDE), np.uint8)
    ok = np.zeros(len(paths), dtype=bool)
    for i, (p, f, dec) in enumerate(zip(paths, flag, decode, strict=True)):
        try:
            data = p.read_bytes()
        except OSError:
            digests.append(b"\0" * 16)
            continue
        digests.append(hashlib.blake2b(data, digest_size=16).digest())
        if not dec:
            ok[i] = data[:2] == b"\xff\xd8"
            continue
        img = cv2.imdecode(np.frombuffer(data, np.uint8), f)
        if img is None:
            continue
        small[i] = cv2.resize(img, (SIDE, SIDE), interpolation=cv2.INTER_AREA)
        ok[i] = True
    return digests, small, ok


def hash_files(paths: Sequence[Path], flags: Sequence[int], workers: int = 2,
               decode: Sequence[bool] | None = None, chunk: int = 256) -> FrameHashes:
    """Read and byte-hash every file; decode and perceptually hash those with ``decode``
    (default all). Threads: file reads, hashlib and cv2 release the GIL. A file that cannot
    be read, or decoded where asked, has ``ok`` False."""
    dec = [True] * len(paths) if decode is None else list(decode)
    starts = range(0, len(paths), chunk)
    with ThreadPoolExecutor(max(1, workers)) as pool:
        parts = list(pool.map(lambda s: _hash_chunk(paths[s:s + chunk], flags[s:s + chunk],
                                                    dec[s:s + chunk]), starts))
    digest = np.frombuffer(b"".join(d for p in parts for d in p[0]), dtype="V16")
    small = np.concatenate([p[1] for p in parts]) if parts else np.zeros((0, SIDE, SIDE),
                                                                         np.uint8)
    ok = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0, bool)
    hashed = np.asarray(dec, dtype=bool) & ok
    code, flat = hash_small(small)
    return FrameHashes(digest, code, hashed, flat & hashed, ok)


def popcount(x: NDArray[np.uint64]) -> NDArray[np.uint8]:
    if hasattr(np, "bitwise_count"):
        return np.asarray(np.bitwise_count(x), dtype=np.uint8)
    return _POP8[x.view(np.uint8)].reshape(*x.shape, 8).sum(axis=-1, dtype=np.uint8)


def nearest(query: NDArray[np.uint64], base: NDArray[np.uint64], workers: int = 2,
            q_block: int = 256, b_block: int = 1 << 15) -> tuple[NDArray[np.uint8],
                                                                 NDArray[np.int64]]:
    """For every query code, the smallest Hamming distance to a base code and a base index at
    that distance (ties: the smallest code value, then its first index; deterministic). An
    empty base gives distance 65 and index -1."""
    dist = np.full(query.size, 65, dtype=np.uint8)
    idx = np.full(query.size, -1, dtype=np.int64)
    if not query.size or not base.size:
        return dist, idx
    uniq, first = np.unique(base, return_index=True)   # equal codes: one distance

    def run(q0: int) -> None:
        q = query[q0:q0 + q_block, None]
        best = np.full(q.shape[0], 65, dtype=np.uint8)
        arg = np.zeros(q.shape[0], dtype=np.int64)
        for b0 in range(0, uniq.size, b_block):
            d = popcount(q ^ uniq[None, b0:b0 + b_block])
            a = d.argmin(axis=1)
            m = d[np.arange(d.shape[0]), a]
            better = m < best
            best[better], arg[better] = m[better], a[better] + b0
        dist[q0:q0 + q_block], idx[q0:q0 + q_block] = best, first[arg]

    with ThreadPoolExecutor(max(1, workers)) as pool:
        list(pool.map(run, range(0, query.size, q_block)))
    return dist, idx
