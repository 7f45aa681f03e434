"""Decompression and size limits: every compressed or large field is checked against its declared shape before
anything is inflated or allocated (issue 18, item 4)."""

from __future__ import annotations

import tracemalloc
import zlib

import msgpack
import numpy as np
import pytest

from quadscout.common import messages as M

KEY = "quadscout/uav1/map/grid"


def zlib_bomb(inflated: int, chunk: int = 2**20) -> bytes:
    """A zlib stream of `inflated` zero bytes (~1000x smaller), made without holding them in memory."""
    c = zlib.compressobj(9)
    zero = bytes(chunk)
    parts = [c.compress(zero) for _ in range(inflated // chunk)]
    return b"".join(parts) + c.flush()


def grid_wire(data: bytes, shape: list[int], **extra) -> bytes:
    wire = M.to_dict(M.OccupancyGrid(M.Header(1.0, 1, "world"), 0.05, 0.0, 0.0, np.zeros((2, 2), np.int8)))
    wire["data"] = {"dtype": "|i1", "shape": shape, "data": data, "zlib": True, **extra}
    return msgpack.packb(wire, use_bin_type=True)


@pytest.fixture(scope="module")
def bomb() -> bytes:
    return zlib_bomb(128 * 2**20)  # 128 MiB of zeros in ~130 kB


def decode_grid(payload: bytes) -> M.OccupancyGrid:
    return M.decode(KEY, payload, M.OccupancyGrid.ENCODING)


def test_a_valid_compressed_grid_still_decodes() -> None:
    occ = (np.arange(300 * 200) % 101).astype(np.int8).reshape(300, 200)
    payload, enc = M.encode(M.OccupancyGrid(M.Header(2.0, 3, "world"), 0.05, -1.0, 2.0, occ))
    got = M.decode(KEY, payload, enc)
    assert np.array_equal(got.data, occ)


@pytest.mark.parametrize(("shape", "what"), [
    ([100, 100], "inflates to more than the 10000 bytes"),  # a small declared shape: inflated only that far
    ([32768, 32768], "more than this field's limit"),  # the true size declared: refused before inflating
    ([2**40, 2**40], "more than this field's limit"),
])
def test_a_zlib_bomb_is_refused_without_inflating_it(bomb, shape, what) -> None:
    payload = grid_wire(bomb, shape)
    assert len(payload) < 200_000
    tracemalloc.start()
    try:
        with pytest.raises(M.DecodeError, match=what) as info:
            decode_grid(payload)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert info.value.field_name == "data" and info.value.key == KEY
    assert peak < 2 * 2**20, f"decoding a bomb allocated {peak / 2**20:.1f} MiB"


def test_truncated_corrupt_and_trailing_zlib_data_are_errors() -> None:
    good = zlib.compress(bytes(100 * 100), 1)
    with pytest.raises(M.DecodeError, match="truncated"):
        decode_grid(grid_wire(good[:-6], [100, 100]))
    with pytest.raises(M.DecodeError, match="corrupt"):
        decode_grid(grid_wire(b"\x78\x9c" + b"\xff" * 40, [100, 100]))
    with pytest.raises(M.DecodeError, match="after the end"):
        decode_grid(grid_wire(good + b"junk", [100, 100]))
    with pytest.raises(M.DecodeError, match="truncated"):  # the stream ends early: fewer cells than declared
        decode_grid(grid_wire(zlib.compress(bytes(50 * 100)), [100, 100]))
    with pytest.raises(M.DecodeError, match="zlib 'yes'"):
        decode_grid(grid_wire(good, [100, 100], zlib="yes"))


def test_the_exact_declared_size_passes_even_when_the_limit_is_met_exactly() -> None:
    spec = M.ArraySpec("|i1", (None,), compress=True, max_bytes=1000)
    raw = {"dtype": "|i1", "shape": [1000], "data": zlib.compress(bytes(1000)), "zlib": True}
    a = M._decode_array(raw, spec, lambda r: M.DecodeError(KEY, "T", "f", r))
    assert a.shape == (1000,)
    raw["shape"] = [1001]
    with pytest.raises(M.DecodeError, match="limit of 1000"):
        M._decode_array(raw, spec, lambda r: M.DecodeError(KEY, "T", "f", r))


def test_an_uncompressed_array_over_its_limit_is_refused() -> None:
    n = M.MAX_ARRAY_BYTES // 4 + 1  # LaserScan ranges are <f4 with the default limit
    wire = M.to_dict(M.LaserScan(M.Header(0.0, 1, "laser"), -1.0, 0.01, 0.1, 30.0, np.ones(3, np.float32)))
    wire["ranges"] = {"dtype": "<f4", "shape": [n], "data": bytes(4 * n)}
    with pytest.raises(M.DecodeError, match="limit"):
        M.decode("quadscout/uav1/sensor/scan", msgpack.packb(wire), M.LaserScan.ENCODING)


def test_a_payload_over_the_limit_is_refused_before_msgpack(monkeypatch) -> None:
    monkeypatch.setattr(M, "MAX_PAYLOAD_BYTES", 1000)
    with pytest.raises(M.DecodeError, match="more than the limit of 1000") as info:
        decode_grid(b"\x00" * 1001)
    assert info.value.field_name == "<payload>"
