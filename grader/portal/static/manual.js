// rlgrade portal: keyboard grading of written answers (the grading page only). No libraries.
(function () {
  "use strict";
  var form = document.getElementById("grading-form");
  if (!form) { return; }
  var boxes = Array.prototype.slice.call(form.querySelectorAll("input[name=item]"));
  var adjustment = document.getElementById("adjustment");
  var comment = document.getElementById("comment");
  var score = document.getElementById("score");
  var base = parseFloat(form.getAttribute("data-base")) || 0;
  var max = parseFloat(form.getAttribute("data-max")) || 0;

  // The score as the server will compute it: base plus the ticked items plus the adjustment, within 0..max.
  var update = function () {
    var total = base + (parseFloat(adjustment.value) || 0);
    boxes.forEach(function (box) {
      if (box.checked) { total += parseFloat(box.getAttribute("data-points")) || 0; }
      box.parentNode.classList.toggle("on", box.checked);
    });
    total = Math.min(Math.max(total, 0), max);
    score.textContent = String(Math.round(total * 100) / 100);
  };
  // Opening an answer claims nothing (a GET must not); the first edit claims it, so that other TAs'
  // "next" passes it by while this one is being graded. If another TA holds it, say so.
  var claimed = form.getAttribute("data-mine") === "1";
  var claim = function () {
    if (claimed || !window.fetch) { return; }
    claimed = true;
    var token = form.elements.csrf_token.value;
    fetch(form.getAttribute("data-claim"), {method: "POST", credentials: "same-origin",
                                            headers: {"X-CSRF-Token": token, "Accept": "application/json"}})
      .then(function (reply) { return reply.ok ? reply.json() : null; })
      .then(function (answer) {
        var note = document.getElementById("claimed");
        if (answer && answer.held_by && note) {
          note.textContent = answer.held_by + note.getAttribute("data-note");
          note.hidden = false;
        }
        var button = document.getElementById("claim");
        if (answer && answer.claimed && button) { button.hidden = true; }
      })
      .catch(function () { claimed = false; });
  };
  boxes.forEach(function (box) { box.addEventListener("change", function () { claim(); update(); }); });
  adjustment.addEventListener("input", function () { claim(); update(); });
  comment.addEventListener("input", claim);

  var submit = function (action, target) {
    form.elements.target.value = target || "";
    var button = document.createElement("input");
    button.type = "hidden"; button.name = "action"; button.value = action;
    form.appendChild(button);
    form.submit();
  };
  // Buttons that go to another answer say which one.
  Array.prototype.forEach.call(form.querySelectorAll("button[data-target]"), function (button) {
    button.addEventListener("click", function () { form.elements.target.value = button.getAttribute("data-target"); });
  });

  document.addEventListener("keydown", function (event) {
    var typing = /^(TEXTAREA|INPUT|SELECT)$/.test(event.target.tagName) && event.target.type !== "checkbox";
    if (event.key === "Enter" && (event.ctrlKey || event.metaKey)) { event.preventDefault(); submit("next"); return; }
    if (typing) {
      if (event.key === "Escape") { event.target.blur(); }
      return;
    }
    if (event.ctrlKey || event.metaKey || event.altKey) { return; }
    var box = boxes.filter(function (b) { return b.getAttribute("data-key") === event.key; })[0];
    if (box) { event.preventDefault(); box.checked = !box.checked; claim(); update(); return; }
    if (event.key === "j" || event.key === "ArrowRight") { event.preventDefault(); submit("next"); }
    else if (event.key === "k" || event.key === "ArrowLeft") {
      var prev = document.getElementById("prev");
      if (prev) { event.preventDefault(); submit("prev", prev.getAttribute("data-target")); }
    }
    else if (event.key === "s") { event.preventDefault(); submit("save"); }
    else if (event.key === "c") { event.preventDefault(); comment.focus(); }
  });
})();
