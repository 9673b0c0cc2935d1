import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rl_jax.replay import ReplayBuffer


def _buffer(capacity=5):
    return ReplayBuffer(capacity, {"x": jax.ShapeDtypeStruct((2,), jnp.float32), "id": jax.ShapeDtypeStruct((), jnp.int32)})


def _items(ids):
    ids = jnp.asarray(ids, jnp.int32)
    return {"x": jnp.stack([ids, -ids], axis=-1).astype(jnp.float32), "id": ids}


def test_circular_writes_wrap_around():
    buf = _buffer(5)
    s = buf.init()
    insert = jax.jit(buf.insert)
    s = insert(s, _items([1, 2]))
    s = insert(s, _items([3, 4]))
    assert int(s.position) == 4 and int(s.size) == 4
    s = insert(s, _items([5, 6]))  # slot 4, then wraps to slot 0
    assert int(s.position) == 1 and int(s.size) == 5
    np.testing.assert_array_equal(s.data["id"], [6, 2, 3, 4, 5])
    np.testing.assert_array_equal(s.data["x"][:, 1], [-6, -2, -3, -4, -5])
    s = insert(s, _items([7, 8]))
    np.testing.assert_array_equal(s.data["id"], [6, 7, 8, 4, 5])
    assert int(s.position) == 3 and int(s.size) == 5


def test_sampling_reaches_every_written_slot_and_no_unwritten_one():
    buf = _buffer(7)
    s = buf.init()
    s = buf.insert(s, _items([1, 2, 3]))  # slots 3..6 never written yet
    sample = jax.jit(lambda s, k: buf.sample(s, k, 4096))
    got = sample(s, jax.random.key(0))
    assert set(np.asarray(got["id"]).tolist()) == {1, 2, 3}  # no zeros: unwritten slots are never drawn
    np.testing.assert_array_equal(got["x"][:, 0], got["id"])  # leaves of one item stay together
    s = buf.insert(s, _items([4, 5, 6, 7, 8]))  # fills and wraps: holds 8, 2..7
    got = sample(s, jax.random.key(1))
    ids = np.asarray(got["id"])
    assert set(ids.tolist()) == {2, 3, 4, 5, 6, 7, 8}
    counts = np.bincount(ids, minlength=9)[2:]
    assert counts.min() > 4096 / 7 * 0.8  # roughly uniform


def test_memory_known_before_allocation_and_clear_error():
    buf = ReplayBuffer(1000, {"obs": jax.ShapeDtypeStruct((17,), jnp.float32), "r": jax.ShapeDtypeStruct((), jnp.float32)})
    assert buf.item_bytes == 18 * 4 and buf.nbytes == 1000 * 72
    huge = ReplayBuffer(2**30, {"obs": jax.ShapeDtypeStruct((100_000,), jnp.float32)})
    with pytest.raises(ValueError, match=r"capacity 1,073,741,824 needs 390.6 TiB \(390.6 KiB per transition\), .* use buffer_capacity <= "):
        huge.check_fits()
    with pytest.raises(ValueError, match="capacity must be a positive integer"):
        ReplayBuffer(0, {"r": jax.ShapeDtypeStruct((), jnp.float32)})


def test_lanes_store_the_same_slots_as_a_grid_and_sample_the_same_items():
    # capacity 6 as 3 rows × 2 lanes: slot i is row i // 2, lane i % 2, so env b of each batch
    # always lands in lane b (the axis that is sharded across devices).
    flat, grid = _buffer(6), ReplayBuffer(6, _buffer(6).item_spec, lanes=2)
    a, b = flat.init(), grid.init()
    assert b.data["x"].shape == (3, 2, 2)
    for ids in ([1, 2], [3, 4, 5, 6], [7, 8]):  # the last insert wraps to row 0
        a, b = flat.insert(a, _items(ids)), grid.insert(b, _items(ids))
    np.testing.assert_array_equal(b.data["id"], [[7, 8], [3, 4], [5, 6]])
    np.testing.assert_array_equal(b.data["id"].reshape(-1), a.data["id"])
    assert (int(b.position), int(b.size)) == (int(a.position), int(a.size)) == (2, 6)
    # items [steps, lanes] (as a collect scan gives them) go in the same slot order
    c = grid.insert(grid.init(), {"x": _items([1, 2, 3, 4])["x"].reshape(2, 2, 2), "id": jnp.array([[1, 2], [3, 4]])})
    np.testing.assert_array_equal(c.data["id"], [[1, 2], [3, 4], [0, 0]])
    key = jax.random.key(3)
    for leaf_a, leaf_b in zip(jax.tree_util.tree_leaves(flat.sample(a, key, 64)), jax.tree_util.tree_leaves(grid.sample(b, key, 64))):
        np.testing.assert_array_equal(leaf_a, leaf_b)
    with pytest.raises(ValueError, match="lanes must be a positive divisor of capacity 6"):
        ReplayBuffer(6, _buffer(6).item_spec, lanes=4)
    with pytest.raises(ValueError, match="inserts must be whole rows of 2 lanes"):
        grid.insert(grid.init(), _items([1, 2, 3]))


@pytest.mark.parametrize("capacity,lanes", [(12, 3), (13, 1)])
def test_successor_is_the_same_envs_next_transition_and_never_about_to_be_overwritten(capacity, lanes):
    """sample_with_successor (SAC's next_action="buffer"): 3 envs insert one item each per step,
    item id = 10 * step + env; the successor of a drawn item is the same env's next step, before
    the buffer wraps and after (as a grid of 3 lanes, and flat where 13 slots wrap mid-step)."""
    buf = ReplayBuffer(capacity, {"x": jax.ShapeDtypeStruct((2,), jnp.float32), "id": jax.ShapeDtypeStruct((), jnp.int32)},
                       lanes=lanes)
    s = buf.init()
    insert = jax.jit(buf.insert)
    draw = jax.jit(lambda s, k: buf.sample_with_successor(s, k, 2048, 3))
    for step in range(9):  # 27 items into 12 or 13 slots: wraps twice
        s = insert(s, _items([10 * step + env for env in range(3)]))
        if step == 0:
            continue  # one step of each env: no successor yet (SAC refuses to learn this early)
        item, succ = draw(s, jax.random.key(step))
        item, succ = np.asarray(item["id"]), np.asarray(succ["id"])
        np.testing.assert_array_equal(succ, item + 10)  # same env (id % 10), next step
        # every item with a successor is drawn: all held steps of every env but the newest
        held = {int(i) for i in np.asarray(s.data["id"]).reshape(-1)}
        assert set(item.tolist()) == {i for i in held if i + 10 in held}, step
