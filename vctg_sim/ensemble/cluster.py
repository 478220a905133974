"""A running dask.distributed cluster as the executor of a command (``--scheduler ADDRESS``).

:func:`scheduler_executor` connects a ``distributed.Client`` to the scheduler at an address,
checks that the scheduler has workers and that they import vctg, and yields
``client.get_executor()``: a ``concurrent.futures.Executor`` to which each stage of a run
submits one task per packing.  Results travel back to this process, which alone writes
files, so the workers need no shared file system -- but they must run the same
environment (vctg and numpy importable, the same versions for results identical to a
local run).

The cluster is not ours: on exit (also on Ctrl-C) only the client is closed.  A stage
stopped early cancels its own pending futures; a task still running on a worker then
finishes there and its result is dropped.  A worker that dies costs only its tasks: the
scheduler reruns them on the other workers (up to its ``allowed-failures``), and a task
lost for good is reported by the stage naming its packing.

:func:`results_in_order` is that per-packing pattern for stages whose results are kept in
memory (measurements): every task submitted, results in order, futures cancelled on any
exception or interrupt, failures named together once the others are in.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import importlib.metadata
import os
import warnings
from collections.abc import Callable, Iterator, Sequence

from tqdm.auto import tqdm

from vctg_sim.packing.compiled_fire import BACKEND_ENV

__all__ = [
    "scheduler_executor",
    "results_in_order",
    "environment_versions",
    "CONNECT_TIMEOUT_S",
    "CLOSE_TIMEOUT_S",
]

#: seconds to wait for the scheduler to answer, and then for its first worker
CONNECT_TIMEOUT_S = 10.0
#: seconds the client may take to close (then it is dropped: the cluster runs on anyway)
CLOSE_TIMEOUT_S = 5.0
#: the packages whose versions must agree for a cluster run to equal a local one (numba: with
#: it FIRE runs compiled, whose packings equal the numpy path's only to rounding)
_PACKAGES = ("vctg", "numpy", "scipy", "numba")


def environment_versions() -> dict:
    """``{package: version}`` of vctg, numpy, scipy and numba (None where not installed) in
    this process, and the FIRE path it selects (``VCTG_SIM_BACKEND``, None where unset); run
    on each worker by :func:`scheduler_executor`: it also proves that the worker imports
    vctg."""
    out: dict[str, str | None] = {}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    out[BACKEND_ENV] = os.environ.get(BACKEND_ENV)
    return out


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


@contextlib.contextmanager
def scheduler_executor(address: str, timeout: float | None = None) -> Iterator[cf.Executor]:
    """Yield ``client.get_executor()`` of a ``distributed.Client`` connected to the
    scheduler at ``address`` (e.g. ``"tcp://10.0.0.5:8786"``); the client is closed on exit.
    ``timeout``: seconds (None: :data:`CONNECT_TIMEOUT_S`).

    ``ValueError`` (one line naming ``address`` and what to do) if ``distributed`` is not
    installed, the scheduler does not answer within ``timeout`` seconds, no worker joins it
    within ``timeout`` seconds, or a worker cannot import vctg.  Workers whose vctg, numpy,
    scipy or numba version or FIRE path differs from this process's give one warning
    (results may then differ from a local run's in the last bits, or be other packings of
    the same ensemble)."""
    if not isinstance(address, str) or not address.strip():
        raise ValueError(
            f"--scheduler: give the scheduler's address (e.g. tcp://HOST:8786), got {address!r}"
        )
    timeout = CONNECT_TIMEOUT_S if timeout is None else float(timeout)
    try:
        import distributed
    except ImportError:
        raise ValueError(
            f"--scheduler {address}: dask.distributed is not installed; "
            "install it with pip install 'vctg[dask]'"
        ) from None
    try:
        client = distributed.Client(address, timeout=timeout, set_as_default=False)
    except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, a malformed address
        raise ValueError(
            f"--scheduler {address}: cannot connect within {timeout:g} s ({_one_line(exc)}); "
            "check the address and that a dask scheduler runs there"
        ) from None
    try:
        _check_workers(client, address, timeout)
        yield client.get_executor()
    finally:
        with contextlib.suppress(Exception):
            client.close(timeout=CLOSE_TIMEOUT_S)


def _check_workers(client, address: str, timeout: float) -> None:
    try:
        client.wait_for_workers(1, timeout=timeout)
    except Exception:  # noqa: BLE001 - a TimeoutError whose type varies with the version
        raise ValueError(
            f"--scheduler {address}: no worker joined the scheduler within {timeout:g} s; "
            f"start workers with: dask worker {address}"
        ) from None
    try:
        found = client.run(environment_versions)
    except Exception as exc:  # noqa: BLE001 - the worker's own error, e.g. ModuleNotFoundError
        raise ValueError(
            f"--scheduler {address}: a worker cannot run vctg ({_one_line(exc)}); "
            "start the workers in the environment where vctg is installed"
        ) from None
    mine = environment_versions()
    differ = sorted(w for w, v in found.items() if v != mine)
    if differ:
        warnings.warn(
            f"--scheduler {address}: {len(differ)} of {len(found)} workers run other "
            f"versions ({differ[0]}: {found[differ[0]]}; here: {mine}); results may differ "
            "from a local run",
            RuntimeWarning,
            stacklevel=3,
        )


def results_in_order(
    executor: cf.Executor,
    fn: Callable[..., object],
    args: Sequence[tuple],
    labels: Sequence[str],
    desc: str,
    progress: bool = True,
) -> list:
    """``[fn(*a) for a in args]`` computed on ``executor``, in order.

    ``args``: one tuple of arguments per task; ``labels``: one name per task (e.g. the
    packing's file name) for the error message.  A task that raised is waited out with the
    others, then all failures are reported in one ``RuntimeError`` naming their labels (the
    first error attached).  Any exception or interrupt in this process cancels the pending
    futures and propagates."""
    futures = [executor.submit(fn, *a) for a in args]
    results: list[object] = [None] * len(futures)
    errors: dict[int, Exception] = {}
    index = {f: i for i, f in enumerate(futures)}
    try:
        with tqdm(total=len(futures), desc=desc, unit="packing", disable=not progress) as bar:
            for fut in cf.as_completed(futures):
                i = index[fut]
                try:
                    results[i] = fut.result()
                except Exception as exc:  # noqa: BLE001 - named once the others are in
                    errors[i] = exc
                bar.update(1)
    except BaseException:
        for f in futures:
            f.cancel()
        raise
    if errors:
        bad = sorted(errors)
        first = errors[bad[0]]
        raise RuntimeError(
            f"{desc}: {len(bad)} of {len(futures)} tasks failed "
            f"({', '.join(str(labels[i]) for i in bad)}); first error: {_one_line(first)}. "
            "Saved packings are kept; rerun to measure again"
        ) from first
    return results
