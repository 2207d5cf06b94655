"""`partaware report` in a real browser: a report built from tiny real runs (SpriteMaze, rnd and part-rnd x 2
seeds, trained here by `partaware train`) is opened in headless Debian chromium through playwright, with
every request that is not a file:// one blocked and counted. Every figure must load and Table II must hold
the paper's six rows and ours. Skipped only where chromium (apt: chromium) or playwright is missing."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from conftest import tiny_flags
from partaware.cli import main

CHROMIUM = "/usr/bin/chromium"
TINY = tiny_flags(
    game="SpriteMaze", maze_size=3, max_episode_steps=20, checkpoint_every=4, torch_threads=1, idm_input="gray84",
    total_steps=128,
)  # fmt: skip
BONUSES = ("rnd", "part-rnd")
SEEDS = (1, 2)


@pytest.fixture(scope="session")
def real_report(tmp_path_factory) -> Path:
    """RUNS_ROOT with 2 bonuses x 2 seeds of real tiny runs (a few seconds each), and its report."""
    root = tmp_path_factory.mktemp("report-runs")
    for bonus in BONUSES:
        for seed in SEEDS:
            run_dir = root / f"{bonus}-s{seed}"
            assert main(["train", *TINY, "--bonus", bonus, "--seed", str(seed), "--run-dir", str(run_dir)]) == 0
    assert main(["report", str(root), "--reps", "200", "--no-progress"]) == 0
    return root / "report"


def _browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright is not installed (pip install -e '.[test]')")
    if not Path(CHROMIUM).is_file() and shutil.which("chromium") is None:
        pytest.skip(f"no chromium at {CHROMIUM} (Debian: apt-get install chromium)")
    return sync_playwright


def test_report_page_loads_offline_in_chromium_with_every_figure_and_table2(real_report):
    sync_playwright = _browser()
    data = json.loads((real_report / "report.json").read_text())
    assert [r["seed"] for r in data["runs"]] == [1, 2, 1, 2], "every tiny run finished an episode"
    blocked: list[str] = []
    failed: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=CHROMIUM if Path(CHROMIUM).is_file() else shutil.which("chromium"),
            args=["--no-sandbox"],
            headless=True,
        )
        try:
            page = browser.new_page()

            def route(r):  # the page must need nothing but itself and the files beside it
                if r.request.url.startswith("file://"):
                    r.continue_()
                else:
                    blocked.append(r.request.url)
                    r.abort()

            page.route("**/*", route)
            page.on("requestfailed", lambda req: failed.append(req.url))
            page.goto((real_report / "index.html").resolve().as_uri())
            page.wait_for_load_state("load")
            images = page.evaluate(
                "Array.from(document.images).map(i => ({src: i.getAttribute('src'), complete: i.complete, "
                "width: i.naturalWidth}))"
            )
            paper_rows = page.locator("#table2 tbody tr.paper")
            paper_methods = [paper_rows.nth(i).get_attribute("data-method") for i in range(paper_rows.count())]
            our_rows = page.locator("#table2 tbody tr.ours")
            our_methods = [our_rows.nth(i).get_attribute("data-method") for i in range(our_rows.count())]
            our_cell = page.locator('#table2 tr.ours[data-method="part-rnd"] td[data-game="SpriteMaze"]').inner_text()
            caveat = page.locator("#table2-caveats .caveat-budget")
            caveat_visible, caveat_text = caveat.is_visible(), caveat.inner_text()
            change_rows = page.locator("#table2 tbody tr.change").count()
            runs_rows = page.locator("#runs tbody tr").count()
        finally:
            browser.close()

    assert not blocked, f"the page asked the network for {blocked}"
    assert not failed, f"requests failed: {failed}"
    srcs = sorted(i["src"] for i in images)
    assert srcs == sorted([data["figures"]["curves"], data["figures"]["idm_accuracy"]])  # SpriteMaze: no rliable
    for img in images:
        assert img["complete"] and img["width"] > 0, f"{img['src']} did not load"
    assert paper_methods == ["Rainbow+ε-greedy", "Rainbow+CTS", "Rainbow+PixelCNN", "Rainbow+ICM", "PPO+RND", "Ours"]
    assert our_methods == list(BONUSES)
    assert "2 seeds" in our_cell and "128 steps" in our_cell
    assert change_rows == 3 and runs_rows == len(BONUSES) * len(SEEDS)
    assert caveat_visible and "cannot confirm or refute" in caveat_text
