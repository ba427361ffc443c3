// The rater page: consent, a practice clip, then one clip at a time; each answer is stored by the server
// (appended and fsynced) before the next clip is shown. Every URL is relative, so a reverse proxy may
// serve the study under any path.
"use strict";

const $ = (id) => document.getElementById(id);
const state = { rater: "", order: [], done: 0, total: 0, replays: 0, practice: null,
                current: null, isPractice: false, plays: 0, firstStart: 0, endedAt: 0, busy: false };

function show(id) {
  for (const s of ["consent", "trial", "end"]) $(s).hidden = s !== id;
}

async function post(url, body) {
  const r = await fetch(url, { method: "POST", headers: { "Content-Type": "application/json" },
                               body: JSON.stringify(body) });
  let data = {};
  try { data = await r.json(); } catch (e) { data = {}; }
  return { status: r.status, data };
}

function setAnswerButtons(on) {
  $("real").disabled = !on;
  $("fake").disabled = !on;
}

function updateProgress() {
  $("progress").max = state.total || 1;
  $("progress").value = state.done;
  $("progress-text").textContent = `${state.done} / ${state.total}`;
}

function showClip(id, practice) {
  state.current = id;
  state.isPractice = practice;
  state.plays = 0;
  state.busy = false;
  const v = $("clip");
  v.src = `clips/${id}.mp4`;
  v.load();
  $("trial-title").textContent = practice ? "Practice clip (this answer is not kept)"
                                          : `Clip ${state.done + 1} of ${state.total}`;
  $("play").textContent = "Play";
  $("play").disabled = false;
  setAnswerButtons(false);
  $("trial-msg").textContent = "Press Play, watch and listen, then answer.";
  updateProgress();
  show("trial");
}

function next() {
  if (state.done >= state.total) {
    updateProgress();
    $("end-text").textContent = `All ${state.total} answers are saved. Thank you; you can close this page.`;
    show("end");
    return;
  }
  showClip(state.order[state.done], false);
}

async function start() {
  const code = $("rater").value.trim();
  if (!/^[A-Za-z0-9][A-Za-z0-9_-]{0,39}$/.test(code)) {
    $("consent-msg").textContent = "Type your rater code: letters, digits, '-' or '_'.";
    return;
  }
  if (!$("agree").checked) {
    $("consent-msg").textContent = "Please tick the box to agree before you start.";
    return;
  }
  const { status, data } = await post("api/session", { rater: code });
  if (status !== 200) {
    $("consent-msg").textContent = data.error || `The server refused (${status}).`;
    return;
  }
  localStorage.setItem("study-rater", code);
  Object.assign(state, { rater: data.rater, order: data.order, done: data.done, total: data.total,
                         replays: data.replays, practice: data.practice });
  const practiced = localStorage.getItem(`study-practised:${data.rater}`) === "1";
  if (data.done === 0 && data.practice && !practiced) {
    showClip(data.practice, true);
  } else {
    next();
  }
}

function play() {
  const v = $("clip");
  if (state.plays > state.replays) return;
  if (state.plays === 0 && !state.firstStart) state.firstStart = performance.now();
  $("play").disabled = true;
  v.currentTime = 0;
  const p = v.play();
  if (p && p.catch) p.catch(() => { $("play").disabled = false; $("trial-msg").textContent = "Press Play again."; });
}

function ended() {
  state.plays += 1;
  state.endedAt = performance.now();
  setAnswerButtons(true);
  const left = state.replays - (state.plays - 1);
  $("play").textContent = "Replay";
  $("play").disabled = left <= 0;
  $("trial-msg").textContent = left > 0 ? `Real or fake? (You may replay ${left} more time${left > 1 ? "s" : ""}.)`
                                        : "Real or fake?";
}

async function answer(which) {
  if (state.busy || $("real").disabled) return;
  state.busy = true;
  setAnswerButtons(false);
  $("play").disabled = true;
  const now = performance.now();
  const record = { rater: state.rater, clip: state.current, answer: which,
                   ms_after_end: Math.round(now - state.endedAt), replays: Math.max(state.plays - 1, 0),
                   watched_ms: Math.round(now - state.firstStart) };
  state.firstStart = 0;
  if (state.isPractice) {
    localStorage.setItem(`study-practised:${state.rater}`, "1");
    next();
    return;
  }
  $("trial-msg").textContent = "Saving…";
  let res;
  try {
    res = await post("api/answer", record);
  } catch (e) {
    res = { status: 0, data: {} };
  }
  if (res.status === 200) {
    state.done = res.data.done;
    next();
  } else if (res.status === 409) {           // already stored (e.g. answered in another tab): resynchronise
    const s = await post("api/session", { rater: state.rater });
    if (s.status === 200) { state.done = s.data.done; next(); }
  } else {
    state.busy = false;
    state.firstStart = now - record.watched_ms;
    setAnswerButtons(true);
    $("trial-msg").textContent = `Your answer was not saved (${res.data.error || "no connection"}). Please answer again.`;
  }
}

document.addEventListener("DOMContentLoaded", () => {
  const params = new URLSearchParams(location.search);
  $("rater").value = params.get("rater") || localStorage.getItem("study-rater") || "";
  $("start").addEventListener("click", start);
  $("play").addEventListener("click", play);
  $("real").addEventListener("click", () => answer("real"));
  $("fake").addEventListener("click", () => answer("fake"));
  $("clip").addEventListener("ended", ended);
  document.addEventListener("keydown", (e) => {
    if ($("trial").hidden || e.target.tagName === "INPUT") return;
    const k = e.key.toLowerCase();
    if (k === "r") answer("real");
    else if (k === "f") answer("fake");
  });
});
