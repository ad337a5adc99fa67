"""The benches count a command whose robot task failed (exit 1, its document printed) as an
outcome, and anything else that ends without a document as an error."""

from __future__ import annotations

import subprocess
import sys

from bench.stackrun import task_doc


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)


def test_a_failed_task_with_its_document_is_an_outcome() -> None:
    p = _run("import json; print(json.dumps({'success': False, 'errors_cm': [1.0]})); "
             "raise SystemExit(1)")
    assert task_doc(p.returncode, p.stdout) == {"success": False, "errors_cm": [1.0]}
    ok = _run("print('{\"success\": true}')")
    assert task_doc(ok.returncode, ok.stdout) == {"success": True}


def test_no_document_or_another_exit_code_is_an_error() -> None:
    failed_stage = _run("import sys; sys.stderr.write('{\"error\": 1}'); raise SystemExit(1)")
    assert task_doc(failed_stage.returncode, failed_stage.stdout) is None
    assert task_doc(3, '{"success": true}') is None  # a service's error reply, no stack
    assert task_doc(2, "") is None
    assert task_doc(None, '{"success": true}') is None  # killed past its deadline
    assert task_doc(0, "[1, 2]") is None and task_doc(0, "not json") is None
