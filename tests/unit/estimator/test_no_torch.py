"""The daemon's side never needs torch: the estimator, the API router and evaluation."""

from __future__ import annotations

import subprocess
import sys


def test_estimator_api_and_evaluation_import_without_torch() -> None:
    code = ("import sys; sys.modules['torch'] = None\n"
            "import cdmsense.estimator, cdmsense.api.models, cdmsense.training.evaluate\n"
            "import cdmsense.training.dataset, cdmsense.training.train\n"
            "print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
