// The icpg console's additions to viser's page: a Stop button always in view and bound to
// Escape and Space, a banner that disables the page while the service cannot be reached, and a
// slider that sends one command when it is released. Everything the page changes still goes
// through viser's websocket (this script only clicks viser's own buttons).
(function () {
  "use strict";
  var STOP_LABEL = "STOP";               // viser's Stop button (hidden; the floating one clicks it)
  var RESUME_LABEL = "Resume";           // viser's Resume button (the floating one clicks it)
  var APPLY_SLIDER_LABEL = "Apply the slider";  // viser's button that sends the slider's value
  var POLL_MS = 1000, POLL_TIMEOUT_MS = 1500, FAILURES_FOR_LOST = 2, RELEASE_DELAY_MS = 300;

  function viserButton(label) {
    var buttons = document.querySelectorAll("#root button");
    for (var i = 0; i < buttons.length; i++) {
      if (buttons[i].textContent.trim() === label) return buttons[i];
    }
    return null;
  }

  function hide(button) {
    // hide the whole GUI row of the button (viser wraps each element in a box)
    var row = button.closest("[data-icpg-row]") || button.parentElement;
    if (row && row.style.display !== "none") row.style.display = "none";
  }

  var lost = false;
  function build() {
    var stop = document.createElement("button");
    stop.id = "icpg-stop";
    stop.type = "button";
    stop.setAttribute("aria-label", "Stop the arm (Escape or Space)");
    stop.innerHTML = "STOP<small>Esc or Space</small>";
    stop.addEventListener("click", pressStop);
    document.body.appendChild(stop);

    // beside it, always in view: the station's state (the status's first line) and Resume
    var beside = document.createElement("div");
    beside.id = "icpg-state";
    beside.setAttribute("role", "status");
    beside.setAttribute("aria-live", "polite");
    var words = document.createElement("span");
    words.id = "icpg-state-text";
    var resume = document.createElement("button");
    resume.id = "icpg-resume";
    resume.type = "button";
    resume.textContent = RESUME_LABEL;
    resume.setAttribute("aria-label", "Resume the arm (beside Stop)");
    resume.addEventListener("click", pressResume);
    beside.appendChild(words);
    beside.appendChild(resume);
    document.body.appendChild(beside);

    var banner = document.createElement("div");
    banner.id = "icpg-lost";
    banner.setAttribute("role", "alert");
    banner.innerHTML = "<div>Connection to the service lost. The controls are disabled " +
      "until it is back.<small>What the page shows may be out of date; " +
      "it reconnects on its own.</small></div>";
    document.body.appendChild(banner);
    setInterval(tidy, 250);
    poll();
  }

  function nameInputs() {
    // viser's text inputs carry a <label for=...> whose id the input does not have: name the
    // input by its label (in the panel and in windows over it), so screen readers (and tests) find it
    var labels = document.querySelectorAll("label[for]");
    for (var i = 0; i < labels.length; i++) {
      var label = labels[i];
      if (document.getElementById(label.htmlFor)) continue;
      var row = label.parentElement && label.parentElement.parentElement &&
        label.parentElement.parentElement.parentElement;
      var input = row && row.querySelector("input:not([type=hidden]), textarea");
      var text = label.textContent.trim();
      if (input && input.getAttribute("aria-label") !== text) input.setAttribute("aria-label", text);
    }
  }

  function tidy() {
    nameInputs();
    var viserStop = viserButton(STOP_LABEL);
    var stop = document.getElementById("icpg-stop");
    if (viserStop) hide(viserStop);
    var apply = viserButton(APPLY_SLIDER_LABEL);
    if (apply) hide(apply);
    if (stop) stop.disabled = lost || !viserStop || viserStop.disabled;
    showState(viserStop);
  }

  function statusLine(viserStop) {
    // the status is the panel's row after the (hidden) Stop row: its first line is the state
    var row = viserStop && (viserStop.closest("[data-icpg-row]") || viserStop.parentElement);
    var next = row && row.nextElementSibling;
    var first = next && next.querySelector("h1, h2, h3, p");
    return first ? first.textContent.trim() : "";
  }

  function showState(viserStop) {
    var text = document.getElementById("icpg-state-text");
    var resume = document.getElementById("icpg-resume");
    if (!text || !resume) return;
    var line = statusLine(viserStop);
    if (text.textContent !== line) text.textContent = line;
    var viserResume = viserButton(RESUME_LABEL);
    var usable = !lost && viserResume && !viserResume.disabled;
    resume.hidden = !usable;
    document.body.classList.toggle("icpg-stopped", line.indexOf("STOPPED") >= 0);
  }

  function pressResume() {
    var viserResume = viserButton(RESUME_LABEL);
    if (!lost && viserResume && !viserResume.disabled) viserResume.click();
  }

  function pressStop() {
    var viserStop = viserButton(STOP_LABEL);
    if (!lost && viserStop && !viserStop.disabled) viserStop.click();
  }

  function setLost(value) {
    if (value === lost) return;
    lost = value;
    document.body.classList.toggle("icpg-lost", lost);
    var root = document.getElementById("root");
    if (root) { if (lost) root.setAttribute("inert", ""); else root.removeAttribute("inert"); }
    tidy();
  }

  var failures = 0;
  function poll() {
    var controller = new AbortController();
    var timer = setTimeout(function () { controller.abort(); }, POLL_TIMEOUT_MS);
    fetch("/icpg/alive", { cache: "no-store", credentials: "same-origin", signal: controller.signal })
      .then(function (answer) {
        clearTimeout(timer);
        if (answer.status === 401) { location.reload(); return; }  // signed out: the login form
        failures = 0;
        setLost(false);
      })
      .catch(function () {
        clearTimeout(timer);
        failures += 1;
        if (failures >= FAILURES_FOR_LOST) setLost(true);
      })
      .finally(function () { setTimeout(poll, POLL_MS); });
  }

  function spaceIsTaken(target) {
    // Space types in a field, presses a focused button, moves a slider: leave it to them
    // (Escape always stops)
    if (!target || !target.tagName) return false;
    var tag = target.tagName.toLowerCase();
    var role = target.getAttribute ? target.getAttribute("role") : null;
    return tag === "input" || tag === "textarea" || tag === "select" || tag === "button" ||
      target.isContentEditable || role === "slider" || role === "option" || role === "button";
  }

  document.addEventListener("keydown", function (event) {
    if (event.key === "Escape" || ((event.key === " " || event.code === "Space") &&
        !spaceIsTaken(event.target))) {
      if (event.repeat) return;
      event.preventDefault();
      pressStop();
    }
  }, true);

  // A slider sends its value when released (pointer up, or a key let go on its thumb).
  var sliding = false, releaseTimer = null;
  function inSlider(target) {
    return !!(target && target.closest && target.closest(".mantine-Slider-root"));
  }
  document.addEventListener("pointerdown", function (event) {
    if (inSlider(event.target)) { sliding = true; clearTimeout(releaseTimer); }
  }, true);
  document.addEventListener("keydown", function (event) {
    if (inSlider(event.target)) clearTimeout(releaseTimer);
  }, true);
  function released() {
    clearTimeout(releaseTimer);
    releaseTimer = setTimeout(function () {
      var apply = viserButton(APPLY_SLIDER_LABEL);
      if (apply && !apply.disabled && !lost) apply.click();
    }, RELEASE_DELAY_MS);
  }
  document.addEventListener("pointerup", function () {
    if (sliding) { sliding = false; released(); }
  }, true);
  document.addEventListener("keyup", function (event) {
    if (inSlider(event.target) && event.key !== "Tab" && event.key !== "Shift") released();
  }, true);

  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", build);
  else build();
})();
