"""ptcore._threads.single_threaded: one BLAS thread inside, the limits restored when the outermost
block of a thread closes, nested blocks free."""

import threading

from ptcore._threads import _get_controller, blas_guard, single_threaded


def _blas_threads():
    # the libraries the guard controls (its controller is built once: a BLAS loaded later is not)
    return {lib.num_threads for lib in _get_controller().lib_controllers if lib.user_api == "blas"}


def test_nested_blocks_keep_one_thread_until_the_outermost_closes():
    before = _blas_threads()
    with single_threaded():
        assert _blas_threads() == {1}
        with single_threaded():
            assert _blas_threads() == {1}
        assert _blas_threads() == {1}  # the inner block left the limit to the outer one
    assert _blas_threads() == before


def test_nesting_is_per_thread():
    from ptcore import _threads

    depths = []

    def worker():
        depths.append(getattr(_threads._local, "depth", 0))
        with single_threaded():
            depths.append(_threads._local.depth)

    with single_threaded(), single_threaded():
        assert _threads._local.depth == 2
        t = threading.Thread(target=worker)
        t.start()
        t.join(5)
    # a block in another thread is that thread's outermost: it sets (and restores) the limits itself
    assert depths == [0, 1] and _threads._local.depth == 0


def test_guard_off_leaves_the_pools_alone():
    before = _blas_threads()
    with blas_guard(False), single_threaded():
        assert _blas_threads() == before
