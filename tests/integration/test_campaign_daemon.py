"""A 1000-trial campaign posted to the real daemon (``cdmsense serve --rig sim``): the daemon
goes on answering while it is created, and the campaign is there whole afterwards.

The campaign (50 depths x 20 repeats) is expanded and written in worker threads, so the event
loop serves other requests meanwhile: ``GET /api/status``, asked over and over from another
connection, is answered several times between the POST going out and its answer coming back
(on a loop held for the whole creation none could be). Only the order of events is checked,
never how long anything took (bench/loop_lag.py has the figures).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

from support.daemon import connected, running_daemon, wait_until

DEPTHS = [10.0 + i for i in range(50)]


def test_status_answers_while_a_1000_trial_campaign_is_created(tmp_path: Path) -> None:
    with running_daemon(tmp_path, "--rig", "sim", "--camera", "none") as daemon, \
            daemon.client(headers=daemon.auth) as client:
        assert wait_until(lambda: connected(client), 30), daemon.log_text()
        answers: list[tuple[float, float, int]] = []  # (sent, answered, status code)
        stop = threading.Event()

        def ask_status() -> None:
            with daemon.client() as poller:
                while not stop.is_set():
                    sent = time.monotonic()
                    code = poller.get("/api/status").status_code
                    answers.append((sent, time.monotonic(), code))

        asker = threading.Thread(target=ask_status, daemon=True)
        asker.start()
        assert wait_until(lambda: len(answers) >= 3, 10)
        posted = time.monotonic()
        created = client.post("/api/campaigns", json={"label": "big", "depths": DEPTHS,
                                                      "repeats": 20}, timeout=60)
        answered = time.monotonic()
        stop.set()
        asker.join(10)
        assert created.status_code == 201, created.text
        view = created.json()
        assert all(code == 200 for _, _, code in answers)
        meanwhile = [a for a in answers if a[0] > posted and a[1] < answered]
        assert len(meanwhile) >= 3, (len(meanwhile), answered - posted)

        # Whole and in order: 1000 trials, each depth once per repeat, as the POST answered.
        assert len(view["trials"]) == 1000
        stored = client.get(f"/api/campaigns/{view['id']}").json()
        assert [t["id"] for t in stored["trials"]] == [t["id"] for t in view["trials"]]
        assert [t["label"] for t in stored["trials"]] == [
            f"big d{d:g} r{r}" for r in range(1, 21) for d in DEPTHS]
        status = client.get("/api/status").json()
        running = 1 if status["trial"] is not None else 0
        assert status["queue"]["waiting"] + running == 1000, status["queue"]
        assert client.post(f"/api/campaigns/{view['id']}/abort").status_code == 200
