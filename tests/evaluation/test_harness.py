"""The batch harness on a LocalCluster of 2 worker processes: results equal a serial run, a failing case is
recorded while the rest complete, a rerun skips finished cases, a dead scheduler is a one-line error."""

from __future__ import annotations

import json
import re
import socket
from pathlib import Path

import cloudpickle
import pytest

pytest.importorskip("distributed")

import _evaluation_cases as cases_mod  # noqa: E402
from _evaluation_cases import marker_case, monte_carlo_case  # noqa: E402

from carmnav.errors import InputError  # noqa: E402
from carmnav.evaluation import CASES_FOLDER, MERGED_FILE, connect, read_results, run_cases  # noqa: E402

# The workers are other processes: send the test helpers by value, whatever their sys.path.
cloudpickle.register_pickle_by_value(cases_mod)



# A dask LocalCluster of worker processes: run apart from the parallel suite (see README's test command).
pytestmark = pytest.mark.cluster

@pytest.fixture(scope="module")
def client():
    """A LocalCluster of 2 worker processes (processes=True: it starts in about 1 s here), one thread each."""
    c, cluster = connect("local", workers=2, processes=True)
    yield c
    c.close()
    cluster.close()


def _cases(n, fail=()):
    return {f"mc-{k:03d}": {"seed": 100 + k, "fail": k in fail} for k in range(n)}


def test_results_equal_a_serial_run(client, tmp_path):
    cases = _cases(8)
    batch = run_cases(monte_carlo_case, cases, tmp_path / "r", client=client, progress=False)
    assert batch.workers == 2
    assert not batch.failed and batch.ran == list(cases)
    serial = {c: monte_carlo_case(**p) for c, p in cases.items()}
    assert batch.results() == serial
    # The cases ran on both worker processes, not in this one.
    assert len({r.worker for r in batch.records}) == 2
    # One file per case, and the merged JSON lines in input order, equal to the per-case files.
    lines = [json.loads(s) for s in (tmp_path / "r" / MERGED_FILE).read_text().splitlines()]
    assert [d["case_id"] for d in lines] == list(cases)
    assert [d["result"] for d in lines] == [serial[c] for c in cases]
    assert sorted(p.stem for p in (tmp_path / "r" / CASES_FOLDER).glob("*.json")) == sorted(cases)
    assert {r.case_id: r.result for r in read_results(tmp_path / "r")} == serial


def test_a_failing_case_is_recorded_and_the_rest_complete(client, tmp_path):
    cases = _cases(6, fail={2, 4})
    batch = run_cases(monte_carlo_case, cases, tmp_path / "r", client=client, progress=False)
    failed = {r.case_id: r for r in batch.failed}
    assert sorted(failed) == ["mc-002", "mc-004"]
    assert failed["mc-002"].error == "ValueError: case with seed 102 fails on purpose"
    assert "fails on purpose" in failed["mc-002"].traceback
    assert batch.results() == {c: monte_carlo_case(**p) for c, p in cases.items() if not p["fail"]}
    on_disk = {r.case_id: r.status for r in read_results(tmp_path / "r")}
    assert on_disk == {c: ("failed" if p["fail"] else "ok") for c, p in cases.items()}


def test_a_rerun_skips_finished_cases(client, tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    cases = {f"m-{k}": {"seed": k, "folder": str(runs)} for k in range(5)}
    first = dict(list(cases.items())[:3])
    run_cases(marker_case, first, tmp_path / "r", client=client, progress=False)
    assert len(list(runs.iterdir())) == 3
    # A crash after case m-1 was written: its file stays; remove m-2's to stand for a case that never finished.
    (tmp_path / "r" / CASES_FOLDER / "m-2.json").unlink()
    batch = run_cases(marker_case, cases, tmp_path / "r", client=client, progress=False)
    assert batch.skipped == ["m-0", "m-1"] and batch.ran == ["m-2", "m-3", "m-4"]
    assert len(list(runs.iterdir())) == 6  # 3 + the 3 that were not finished
    assert batch.results() == {c: {"square": p["seed"] ** 2} for c, p in cases.items()}
    # Nothing left to do: no case runs and no cluster is needed.
    again = run_cases(marker_case, cases, tmp_path / "r", scheduler="tcp://127.0.0.1:1", progress=False)
    assert again.ran == [] and len(list(runs.iterdir())) == 6


def test_a_failed_case_is_retried_on_rerun_unless_asked_not_to(client, tmp_path):
    cases = _cases(3, fail={1})
    run_cases(monte_carlo_case, cases, tmp_path / "r", client=client, progress=False)
    kept = run_cases(monte_carlo_case, cases, tmp_path / "r", client=client, progress=False, retry_failed=False)
    assert kept.ran == [] and [r.case_id for r in kept.failed] == ["mc-001"]
    cases["mc-001"]["fail"] = False  # fixed: new params, so the case runs again
    fixed = run_cases(monte_carlo_case, cases, tmp_path / "r", client=client, progress=False)
    assert fixed.ran == ["mc-001"] and not fixed.failed


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_dead_scheduler_is_a_clear_error_and_nothing_is_lost(tmp_path):
    cases = _cases(3)
    (tmp_path / "r" / CASES_FOLDER).mkdir(parents=True)
    keep = tmp_path / "r" / CASES_FOLDER / "mc-000.json"
    keep.write_text(json.dumps({"version": 1, "case_id": "mc-000", "status": "ok", "params": cases["mc-000"],
                                "result": {"pi": 3.0, "mean": 0.0}}))
    address = f"tcp://127.0.0.1:{_free_port()}"
    with pytest.raises(InputError, match=f"scheduler {address} did not answer within 2 s") as e:
        run_cases(monte_carlo_case, cases, tmp_path / "r", scheduler=address, timeout_s=2, progress=False)
    assert "\n" not in str(e.value)
    assert json.loads(keep.read_text())["result"] == {"pi": 3.0, "mean": 0.0}


def test_bad_cases_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="appears twice"):
        run_cases(monte_carlo_case, [("a", {"seed": 1}), ("a", {"seed": 2})], tmp_path, progress=False)
    with pytest.raises(InputError, match="names a file"):
        run_cases(monte_carlo_case, {"../x": {"seed": 1}}, tmp_path, progress=False)
    with pytest.raises(InputError, match="give 'local' or an address"):
        run_cases(monte_carlo_case, {"a": {"seed": 1}}, tmp_path, scheduler="nowhere", progress=False)


def test_an_address_that_is_not_a_dask_scheduler_is_a_clear_error(tmp_path):
    """A TCP server that answers with an HTTP error (not the dask protocol): one-line InputError, nothing run.

    Run in a subprocess: in this process, a LocalCluster started after the failed connection sometimes hung
    (twice in two sessions, in the test that followed), so the failed client's leftovers stay in their own
    process."""
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent("""
        import socket, sys, threading
        from carmnav.errors import InputError
        from carmnav.evaluation import run_cases
        sys.path.insert(0, sys.argv[2])
        from _evaluation_cases import monte_carlo_case

        srv = socket.socket()
        srv.bind(("127.0.0.1", 0))
        srv.listen(4)
        srv.settimeout(10)

        def serve():
            for _ in range(4):
                try:
                    conn, _ = srv.accept()
                except OSError:
                    return
                with conn:
                    conn.sendall(b"HTTP/1.1 400 Bad Request\\r\\nContent-Length: 0\\r\\n\\r\\n" * 8)

        threading.Thread(target=serve, daemon=True).start()
        try:
            run_cases(monte_carlo_case, {"mc-000": {"seed": 1}}, sys.argv[1],
                      scheduler=f"tcp://127.0.0.1:{srv.getsockname()[1]}", timeout_s=2, progress=False)
        except InputError as e:
            print("INPUTERROR", e)
    """)
    here = str(Path(__file__).resolve().parent)
    res = subprocess.run([sys.executable, "-c", script, str(tmp_path / "r"), here], capture_output=True,
                         text=True, encoding="utf-8", timeout=120)
    line = next((x for x in res.stdout.splitlines() if x.startswith("INPUTERROR")), "")
    assert re.match(r"^INPUTERROR scheduler tcp://127\.0\.0\.1:\d+ (did not answer|answered but not)", line), \
        res.stdout + res.stderr
    assert not list((tmp_path / "r" / CASES_FOLDER).glob("*.json"))


def test_numpy_results_are_stored_as_plain_json(tmp_path):
    import numpy as np
    from _evaluation_cases import numpy_case

    # Its own in-process cluster: twice (once in each of two sessions), on the module's process cluster right
    # after the test above, this test waited forever with the workers gone and only their nannies alive (cause
    # not found); what it checks is the JSON storage, not the processes. The case timeout bounds any wait.
    batch = run_cases(numpy_case, {"a": {"seed": 4}}, tmp_path / "r", workers=1, processes=False,
                      case_timeout_s=120.0, progress=False)
    rng = np.random.default_rng(4)
    assert batch.results()["a"] == {"x": rng.standard_normal(), "v": rng.integers(0, 9, 3).tolist(), "n": 4,
                                    "bad": None}
    line = json.loads((tmp_path / "r" / MERGED_FILE).read_text())
    assert line["result"]["bad"] is None and line["status"] == "ok"


def test_a_hung_case_times_out_and_the_rest_complete(tmp_path):
    """A case that runs far past ``case_timeout_s`` is recorded failed, its worker restarted, the others done."""
    import time

    from _evaluation_cases import sleepy_case

    cases = {"hung": {"seed": 0, "sleep_s": 120.0}, **{f"q{k}": {"seed": k, "sleep_s": 0.05} for k in range(4)}}
    t0 = time.perf_counter()
    batch = run_cases(sleepy_case, cases, tmp_path / "r", workers=2, case_timeout_s=3.0, progress=False)
    wall = time.perf_counter() - t0
    assert [r.case_id for r in batch.failed] == ["hung"]
    assert batch.failed[0].error.startswith("CaseTimeout")
    assert batch.results() == {f"q{k}": {"seed": k} for k in range(4)}
    assert wall < 100.0  # far less than the hung case's 120 s: the batch did not wait for it
    assert json.loads((tmp_path / "r" / CASES_FOLDER / "hung.json").read_text())["status"] == "failed"


def test_a_worker_that_dies_fails_only_its_case(tmp_path):
    import dask
    from _evaluation_cases import dying_case

    cases = {"dies": {"seed": 0, "die": True}, **{f"ok{k}": {"seed": k} for k in range(3)}}
    # no retries: by default the scheduler reruns a task whose worker died (allowed-failures 3), so the dying
    # case would also end the worker an ok case is about to run on; the harness's property is about one death
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        batch = run_cases(dying_case, cases, tmp_path / "r", workers=2, case_timeout_s=60.0, progress=False)
    assert [r.case_id for r in batch.failed] == ["dies"]
    assert batch.results() == {f"ok{k}": {"seed": k} for k in range(3)}


def test_a_bad_case_timeout_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="case_timeout_s"):
        run_cases(monte_carlo_case, _cases(1), tmp_path / "r", case_timeout_s=-1.0, progress=False)
