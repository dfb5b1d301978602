// beambots console: renders the robot list the server streams, sends the buttons' requests.
// No framework, no build step: everything here is served by `beambots console` itself.
"use strict";

const csrf = document.querySelector('meta[name="csrf-token"]').content;
// How each kind of state is drawn besides its colour: an icon and a word (never colour alone).
const KIND_ICON = {safe: "\u2714", operational: "\u25B2", transient: "\u25D0", fault: "\u2716", gone: "\u2014"};
let states = {};  // state -> kind, from the server (the spec's vocabulary)
let live = false;
let source = null;
const cards = new Map();  // robot key -> article

function $(sel, root) { return (root || document).querySelector(sel); }
function when(wall) { return wall ? new Date(wall * 1000).toLocaleTimeString() : "?"; }

function setLive(state, text) {
  live = state === "live";
  const el = $("#live");
  el.dataset.live = state;
  $("#live-text").textContent = text;
}

function connect() {
  source = new EventSource("/events");
  source.addEventListener("open", () => setLive("live", "Live"));
  source.addEventListener("snapshot", (ev) => { setLive("live", "Live"); render(JSON.parse(ev.data)); });
  source.addEventListener("error", () => {
    setLive("down", "Live connection lost: showing the last known state (Disarm all still works)");
  });
}

function post(url, body) {
  return fetch(url, {
    method: "POST", credentials: "same-origin",
    headers: {"Content-Type": "application/json", "X-CSRF-Token": csrf},
    body: JSON.stringify(body || {}),
  }).then((r) => r.json().catch(() => ({ok: false, error: {code: "http_" + r.status, message: r.statusText}})));
}

function robotUrl(r, action) { return r.url + "/" + action; }

function text(el, value) { el.textContent = value == null || value === "" ? "\u2013" : String(value); }

function causes(c) {
  if (!c) return "\u2013";
  let s = "arm: " + (c.arm || "\u2013") + ", disarm: " + (c.disarm || "\u2013") +
    ", last transition: " + (c.state || "\u2013");
  if (c.acknowledged) {
    s += "; acknowledged by " + (c.acknowledged.operator || "?") + " at " + when(c.acknowledged.wall) +
      ": " + (c.acknowledged.reason || "");
  }
  return s;
}

function guardian(g) {
  if (g == null) return "not used";
  if (!g.known) return "health unknown";
  return (g.healthy ? "healthy" : "LOST (callbacks run in the robot process)") + " (pid " + g.pid + ")";
}

function lastDisarm(d) {
  if (!d) return "\u2013";
  if (d.ok) return "ok, " + d.callbacks + " callback(s) in " + d.seconds.toFixed(3) + " s";
  return "FAILED: " + d.failures.map((f) => f.path + " " + f.kind + " (" + f.detail + ")").join("; ");
}

function card(r) {
  let el = cards.get(r.key);
  if (el) return el;
  el = $("#robot-card").content.firstElementChild.cloneNode(true);
  const id = "robot-" + r.key.replace(/[^A-Za-z0-9_-]/g, "_");
  el.id = id;
  $(".name", el).id = id + "-name";
  el.setAttribute("aria-labelledby", id + "-name");
  $(".arm", el).addEventListener("click", () => act(el, "arm"));
  $(".disarm", el).addEventListener("click", () => act(el, "disarm"));
  $(".force", el).addEventListener("click", () => askForce(el));
  $(".journal", el).addEventListener("click", () => showJournal(el));
  cards.set(r.key, el);
  return el;
}

function render(snap) {
  states = snap.states || states;
  const box = $("#robots");
  const keys = new Set();
  snap.robots.forEach((r, i) => {
    keys.add(r.key);
    const el = card(r);
    el.robot = r;
    const state = r.gone ? "gone" : (r.safety_state || "unknown");
    const kind = r.gone ? "gone" : (states[state] || "unknown");
    el.dataset.robot = r.name;
    el.dataset.key = r.key;
    el.dataset.safetyState = state;
    el.dataset.kind = kind;
    text($(".name", el), r.name);
    text($(".where", el), r.where);
    $(".icon", el).textContent = KIND_ICON[kind] || "?";
    const label = r.gone
      ? "GONE: " + (r.gone_reason || "process " + r.pid + " is gone") + " (last known: " + (r.safety_state || "unknown") + ")"
      : state.toUpperCase();
    $(".state-text", el).textContent = label;
    $(".state", el).setAttribute("aria-label", "Safety state of " + r.name + ": " + label);
    text($(".operational", el), r.gone ? "\u2013" : r.operational_state);
    text($(".causes", el), causes(r.last_causes));
    text($(".blockers", el), (r.arm_blockers || []).join(", ") || "none");
    text($(".guardian", el), guardian(r.guardian));
    text($(".last-disarm", el), lastDisarm(r.last_disarm));
    el.querySelectorAll(".actions button").forEach((b) => { b.disabled = r.gone; });
    $(".journal", el).hidden = r.source !== "local";  // a fleet robot's journal is on its own machine
    const errs = $(".errors", el);
    errs.replaceChildren(...r.hardware_errors.slice().reverse().map((e) => {
      const li = document.createElement("li");
      li.textContent = when(e.wall) + "  " + e.path + ": " + e.error;
      return li;
    }));
    $(".errors-box", el).hidden = r.hardware_errors.length === 0;
    const hint = $(".hint", el);
    hint.hidden = kind !== "fault" && !(r.gone && r.safety_state && r.safety_state !== "disarmed");
    hint.textContent = r.gone
      ? "Last known " + r.safety_state + ": check the robot (a guardian, when it runs one, disarms it)."
      : "Hardware may not be safe: check the robot, then Force disarm.";
    if (r.gone && !el.dataset.goneShown) {
      const out = $(".outcome", el);
      out.textContent = "";
      delete out.dataset.ok;
    }
    el.dataset.goneShown = r.gone ? "1" : "";
    const tl = $(".timeline", el);
    const items = r.timeline.slice().reverse().map((t) => {
      const li = document.createElement("li");
      li.textContent = when(t.wall) + "  " + t.from_state + " \u2192 " + t.to_state + "  (" + (t.cause || "?") + ")";
      return li;
    });
    if (items.length === 0) {
      const li = document.createElement("li");
      li.className = "none";
      li.textContent = "none since the robot process started";
      items.push(li);
    }
    tl.replaceChildren(...items);
    if (box.children[i] !== el) box.insertBefore(el, box.children[i] || null);
  });
  for (const [key, el] of cards) {
    if (!keys.has(key)) { el.remove(); cards.delete(key); }
  }
  $("#empty").hidden = snap.robots.length > 0;
  const notices = [];
  if (snap.problem) notices.push(snap.problem);
  const estop = snap.fleet && snap.fleet.estop;
  if (estop) {
    notices.push("Fleet e-stop held (by " + (estop.operator || "?") + ": " + (estop.reason || "no reason") +
      "): fleet robots refuse to arm until `beambots fleet release`.");
  }
  const notice = $("#notice");
  notice.hidden = notices.length === 0;
  notice.textContent = notices.join(" ");
}

function outcome(el, what, resp) {
  const out = $(".outcome", el);
  if (resp.ok) {
    out.dataset.ok = "true";
    out.textContent = what + ": done (" + (resp.result.safety_state || "?") + ")";
  } else {
    out.dataset.ok = "false";
    const e = resp.error || {};
    out.textContent = what + " not done [" + e.code + "]: " + (e.message || "");
  }
}

function act(el, action) {
  const r = el.robot;
  const what = action === "arm" ? "Arm" : "Disarm";
  $(".outcome", el).textContent = what + ": sent\u2026";
  post(robotUrl(r, action)).then((resp) => outcome(el, what, resp),
    (err) => outcome(el, what, {ok: false, error: {code: "unreachable", message: String(err)}}));
}

let forceTarget = null;

function askForce(el) {
  forceTarget = el;
  $("#force-robot").textContent = el.robot.name;
  $("#force-problem").textContent = "";
  $("#force-reason").value = "";
  $("#force-dialog").showModal();
  $("#force-operator").focus();
}

function confirmForce(ev) {
  ev.preventDefault();
  const operator = $("#force-operator").value.trim();
  const reason = $("#force-reason").value.trim();
  if (!operator || !reason) {
    $("#force-problem").textContent = "Both an operator and a reason are required: who acknowledges, and why the hardware is safe.";
    return;
  }
  const el = forceTarget;
  $("#force-dialog").close();
  post(robotUrl(el.robot, "force-disarm"), {operator, reason}).then((resp) => outcome(el, "Force disarm", resp),
    (err) => outcome(el, "Force disarm", {ok: false, error: {code: "unreachable", message: String(err)}}));
}

function showJournal(el) {
  const r = el.robot;
  $("#journal-title").textContent = "Journal of " + r.name;
  $("#journal-where").textContent = "Loading\u2026";
  $("#journal-records").replaceChildren();
  $("#journal-dialog").showModal();
  fetch(robotUrl(r, "journal"), {credentials: "same-origin"}).then((x) => x.json()).then((resp) => {
    if (!resp.journal) { $("#journal-where").textContent = "This robot keeps no journal."; return; }
    $("#journal-where").textContent = resp.journal + ": last " + resp.records.length + " record(s)";
    $("#journal-records").replaceChildren(...resp.records.slice().reverse().map((rec) => {
      const li = document.createElement("li");
      li.textContent = when(rec.wall) + "  #" + rec.id + " " + rec.kind + " " + JSON.stringify(rec.fields);
      return li;
    }));
  }, (err) => { $("#journal-where").textContent = "Could not read the journal: " + err; });
}

function disarmAll(ev) {
  // Live: send it from the script and show the outcome. Not live, or the request
  // fails: let the browser post the form itself (a plain request, no script needed).
  if (!live) return;
  ev.preventDefault();
  const form = ev.target;
  post("/api/disarm-all").then((resp) => {
    if (!resp.ok) { form.submit(); return; }
    for (const res of resp.results) {
      const el = cards.get(res.key);
      if (el) outcome(el, "Disarm (all)", {ok: res.ok, result: res, error: {code: res.code, message: res.message}});
    }
  }, () => form.submit());
}

document.addEventListener("DOMContentLoaded", () => {
  $("#disarm-all").addEventListener("submit", disarmAll);
  $("#force-form").addEventListener("submit", confirmForce);
  $("#force-cancel").addEventListener("click", () => $("#force-dialog").close());
  $("#journal-close").addEventListener("click", () => $("#journal-dialog").close());
  fetch("/api/state", {credentials: "same-origin"}).then((x) => x.json()).then(render, () => {});
  connect();
});
