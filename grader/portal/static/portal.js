// rlgrade portal: the only script. No build step, no libraries.
(function () {
  "use strict";

  // Sign-in links carry the token in the URL fragment, which browsers never send to a server
  // (so it stays out of access logs and Referer headers): copy it into the form and send it.
  var signin = document.getElementById("signin-form");
  var fromLink = function () {
    var match = /(?:^#|&)token=([^&]+)/.exec(window.location.hash);
    if (signin && match) {
      signin.elements.token.value = decodeURIComponent(match[1]);
      window.history.replaceState(null, "", window.location.pathname);
      signin.submit();
    }
  };
  fromLink();
  // The link opened in a tab already on the sign-in page only changes the fragment: no new page load.
  window.addEventListener("hashchange", fromLink);

  // A submission being graded: ask for its status until it is done, then show the feedback.
  var status = document.querySelector("[data-status-url]");
  if (status) {
    var url = status.getAttribute("data-status-url");
    var polls = 0;
    var hint = 0;
    var next = function () {
      polls += 1;
      // Quick at first (most gradings take seconds), then gentler on the server; far back in a queue,
      // as often as the server asks (poll_ms).
      window.setTimeout(poll, Math.max(polls < 60 ? 500 : 3000, hint));
    };
    var poll = function () {
      fetch(url, { credentials: "same-origin", headers: { "Accept": "application/json" } })
        .then(function (response) { return response.ok ? response.json() : Promise.reject(response.status); })
        .then(function (state) {
          if (state.done) { window.location.reload(); return; }
          hint = state.poll_ms || 0;
          status.textContent = state.label;
          status.className = "badge state-" + state.state;
          next();
        })
        .catch(next);
    };
    next();
  }

  // Buttons that ask before they act (releasing grades, regrading everything).
  Array.prototype.forEach.call(document.querySelectorAll("form[data-confirm]"), function (form) {
    form.addEventListener("submit", function (event) {
      if (!window.confirm(form.getAttribute("data-confirm"))) { event.preventDefault(); }
    });
  });
})();
