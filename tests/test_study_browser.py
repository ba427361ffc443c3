"""The rater page in a real browser (Debian's chromium + chromium-driver through selenium): two raters at once,
one reloading half-way, then `study score --json` against the answers the test gave."""

from __future__ import annotations

import json
import shutil
import threading

import pytest

webdriver = pytest.importorskip("selenium.webdriver")
if not (shutil.which("chromium") and shutil.which("chromedriver")):
    pytest.skip("chromium and chromium-driver are not installed (scripts/bootstrap.sh installs them)",
                allow_module_level=True)

from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402
from study_fixture import make_study  # noqa: E402

from app.cli import main  # noqa: E402
from app.jobs.study import load_manifest  # noqa: E402
from app.study.server import Background, Study  # noqa: E402


def _driver():
    """Headless chromium that may start sound without a gesture (clips have audio)."""
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    opts = Options()
    opts.binary_location = shutil.which("chromium")
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--mute-audio",
              "--autoplay-policy=no-user-gesture-required", "--window-size=900,800"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=opts)


def _button(d, text: str):
    """The button whose visible text is `text`."""
    return d.find_element(By.XPATH, f"//button[normalize-space()='{text}']")


def _wait(d, cond, timeout: float = 30):
    return WebDriverWait(d, timeout, poll_frequency=0.05).until(cond)


def _current_clip(d) -> str:
    """The id of the clip on screen (from the video's src: the page knows nothing else about it)."""
    return d.find_element(By.ID, "clip").get_attribute("src").rsplit("/", 1)[-1].removesuffix(".mp4")


def _start(d, url: str, code: str, typed: bool = True) -> None:
    """Consent screen: code, agreement, Start."""
    d.get(url)
    box = d.find_element(By.ID, "rater")
    if typed:
        box.clear()
        box.send_keys(code)
    else:
        assert box.get_attribute("value") == code      # remembered by the page after a reload
    d.find_element(By.ID, "agree").click()
    _button(d, "Start").click()


def _watch(d, replay: bool = False) -> None:
    """Play the clip to its end (and once more with Replay); the answer buttons stay off until then."""
    assert not _button(d, "Real").is_enabled() and not _button(d, "Fake").is_enabled()
    _button(d, "Play").click()
    _wait(d, lambda x: _button(x, "Real").is_enabled())
    if replay:
        _button(d, "Replay").click()
        _wait(d, lambda x: not _button(x, "Real").is_enabled() or x.find_element(By.ID, "clip").get_property("ended"))
        _wait(d, lambda x: x.find_element(By.ID, "clip").get_property("ended") and _button(x, "Real").is_enabled())


def _rate(url: str, code: str, rule, log: list, reload_after: int | None, errors: list) -> None:
    """One rater taking the whole study; answers (clip, answer, replayed) go to `log`."""
    d = _driver()
    try:
        _start(d, url, code)
        _wait(d, lambda x: "Practice" in x.find_element(By.ID, "trial-title").text)
        _watch(d)
        _button(d, "Fake").click()
        n = 0
        while True:
            _wait(d, lambda x, n=n: not x.find_element(By.ID, "end").get_property("hidden")
                  or x.find_element(By.ID, "trial-title").text.startswith(f"Clip {n + 1} of"))
            if not d.find_element(By.ID, "end").get_property("hidden"):
                break
            clip = _current_clip(d)
            replay = n == 1
            _watch(d, replay=replay)
            ans = rule(clip, n)
            if n == 0:                                   # the keyboard works as well as the buttons
                d.find_element(By.TAG_NAME, "body").send_keys(ans[0])
            else:
                _button(d, ans.capitalize()).click()
            log.append((clip, ans, replay))
            n += 1
            _wait(d, lambda x, n=n: x.find_element(By.ID, "progress").get_attribute("value") == str(n))
            if reload_after is not None and n == reload_after:
                d.refresh()
                _start(d, url, code, typed=False)
                _wait(d, lambda x, n=n: x.find_element(By.ID, "trial-title").text.startswith(f"Clip {n + 1} of"))
        assert "saved" in d.find_element(By.ID, "end-text").text
    except Exception as e:  # noqa: BLE001 - reported by the main thread
        errors.append(f"{code}: {e!r}")
    finally:
        d.quit()


def test_two_raters_complete_the_study_and_scores_match(tmp_path, capsys):
    folder = make_study(tmp_path / "study", n_utts=2, seconds=0.6)
    m = load_manifest(folder)
    cond = {c["id"]: c["condition"] for c in m["clips"]}
    study = Study(folder)
    logs: dict[str, list] = {"ann": [], "bob": []}
    rules = {"ann": lambda clip, n: "fake" if cond[clip] != "real" else ("real" if n % 2 else "fake"),
             "bob": lambda clip, n: "real"}
    errors: list[str] = []
    with Background(study) as url:
        threads = [threading.Thread(target=_rate, args=(url, r, rules[r], logs[r], 2 if r == "ann" else None, errors))
                   for r in logs]
        for t in threads:
            t.start()
        for t in threads:
            t.join(180)
    assert not errors, errors
    for r, log in logs.items():
        assert sorted(c for c, _, _ in log) == sorted(cond), f"{r} answered every clip exactly once"
    capsys.readouterr()
    assert main(["study", "score", str(folder), "--json", "--bootstrap", "200"]) == 0
    out = json.loads(capsys.readouterr().out)
    answers = [(cond[c], a) for log in logs.values() for c, a, _ in log]
    want = {"hits": sum(k != "real" and a == "fake" for k, a in answers),
            "misses": sum(k != "real" and a == "real" for k, a in answers),
            "false_alarms": sum(k == "real" and a == "fake" for k, a in answers),
            "correct_rejects": sum(k == "real" and a == "real" for k, a in answers)}
    assert out["conditions"]["blstm"]["counts"] == want
    assert out["n_answers"] == 8 and out["n_raters"] == 2
    raters = {r["rater"]: r for r in out["raters"]}
    assert raters["bob"]["flags"] == ["always 'real'"] and raters["ann"]["flags"] == []
    lines = [json.loads(x) for x in (folder / "responses" / "ann.jsonl").read_text().splitlines()]
    assert [x["clip"] for x in lines] == [c for c, _, _ in logs["ann"]]
    assert [x["replays"] for x in lines] == [int(rep) for _, _, rep in logs["ann"]]
    assert all(x["ms_after_end"] >= 0 and x["watched_ms"] >= 500 for x in lines)
