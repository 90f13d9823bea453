// The researcher dashboard's live views: the open sessions, one student's belief chart,
// sessions and decisions. Everything is fetched from /dashboard/api/ and drawn with the DOM
// (text only, never HTML from data) and inline SVG; no external libraries.
(function () {
  "use strict";

  const SVG_NS = "http://www.w3.org/2000/svg";

  class LoggedOut extends Error {}

  function el(tag, attrs, children) {
    const node = document.createElement(tag);
    for (const [name, value] of Object.entries(attrs || {})) {
      if (value !== null && value !== undefined) node.setAttribute(name, String(value));
    }
    for (const child of children || []) {
      node.append(child instanceof Node ? child : document.createTextNode(String(child)));
    }
    return node;
  }

  function svg(tag, attrs, text) {
    const node = document.createElementNS(SVG_NS, tag);
    for (const [name, value] of Object.entries(attrs || {})) node.setAttribute(name, String(value));
    if (text !== undefined) node.textContent = String(text);
    return node;
  }

  async function getJSON(url) {
    const response = await fetch(url, { credentials: "same-origin", headers: { Accept: "application/json" } });
    if (response.status === 401 || response.status === 403) throw new LoggedOut();
    if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
    return response.json();
  }

  function clock(seconds) {
    const s = Math.max(0, Math.round(seconds));
    return `${Math.floor(s / 60)}:${String(s % 60).padStart(2, "0")}`;
  }

  function percent(value) {
    return value === null || value === undefined ? "–" : `${Math.round(value * 100)}%`;
  }

  function when(ms) {
    return ms === null || ms === undefined ? "–" : new Date(ms).toLocaleString();
  }

  function fill(tbody, rows) {
    tbody.replaceChildren(...rows);
  }

  // Poll `refresh` every `seconds`; stop and say so once the login has expired.
  function poll(seconds, status, refresh) {
    let timer = null;
    async function tick() {
      try {
        await refresh();
        timer = window.setTimeout(tick, seconds * 1000);
      } catch (error) {
        if (error instanceof LoggedOut) {
          status.textContent = "Your login has expired. Reload the page to log in again.";
        } else {
          status.textContent = `Could not refresh (${error.message}); retrying.`;
          timer = window.setTimeout(tick, seconds * 1000);
        }
      }
    }
    tick();
    return () => window.clearTimeout(timer);
  }

  // --- the overview's live sessions ------------------------------------------------------

  function liveSessions(table) {
    const status = document.getElementById("live-status");
    const tbody = table.querySelector("tbody");
    const seconds = Number(table.dataset.refresh) || 5;
    poll(seconds, status, async () => {
      const data = await getJSON(table.dataset.liveUrl);
      fill(tbody, data.sessions.map((s) => el("tr", { "data-student-id": s.student_id }, [
        el("th", { scope: "row" }, [
          el("a", { href: `/dashboard/students/${encodeURIComponent(s.student_id)}` }, [s.student_id]),
          s.demo ? " (demo)" : "",
        ]),
        el("td", {}, [s.condition]),
        el("td", {}, [s.session_number]),
        el("td", {}, [s.problem || "–"]),
        el("td", {}, [s.attempt]),
        el("td", {}, [s.phase === "help" ? `help: ${s.help_action}` : "answering"]),
        el("td", {}, [`${s.right} / ${s.attempts}`]),
        el("td", { class: "time-left" }, [s.time_left_s > 0 ? clock(s.time_left_s) : "time up"]),
        el("td", {}, [(s.tablets > 0 ? "connected" : "not connected") + ROBOT_TEXT[s.robot || "none"]]),
      ])));
      const n = data.sessions.length;
      status.textContent = n === 0 ? "No session is open right now." : `${n} session${n === 1 ? "" : "s"} open.`;
    });
  }

  // A physical robot attached to the session, or the on-screen robot standing in for it.
  const ROBOT_TEXT = {
    none: "; on-screen robot",
    attached: "; physical robot speaking",
    silent: "; physical robot silent, on-screen robot speaking",
  };

  // --- one student ---------------------------------------------------------------------

  function studentNow(list, data) {
    const live = data.live;
    const facts = [
      ["Accuracy", `${data.accuracy.right} right of ${data.accuracy.attempts} attempts (${percent(data.accuracy.accuracy)})`],
    ];
    if (live) {
      facts.unshift(
        ["Session", `${live.session_number} (in progress; tablet ${data.tablets > 0 ? "connected" : "not connected"})`],
        ["Problem", `${live.problem || "–"}, attempt ${live.attempt}`],
        ["Doing", live.phase === "help" ? `help: ${live.help_action}` : "answering"],
        ["Time left", live.time_left_s > 0 ? clock(live.time_left_s) : "time up"],
      );
    } else {
      facts.unshift(["Session", "none open"]);
    }
    list.replaceChildren(...facts.flatMap(([term, value]) => [el("dt", {}, [term]), el("dd", {}, [value])]));
  }

  function sessionsTable(tbody, sessions) {
    fill(tbody, sessions.map((s) => el("tr", {}, [
      el("th", { scope: "row" }, [s.session_number]),
      el("td", {}, [when(s.started_ms)]),
      el("td", {}, [s.ended_ms === null ? "in progress" : when(s.ended_ms)]),
      el("td", {}, [`${s.right} / ${s.attempts}`]),
      el("td", {}, [percent(s.first_attempt_accuracy)]),
      el("td", {}, [Object.entries(s.actions).map(([a, n]) => `${a} ×${n}`).join(", ") || "none"]),
    ])));
  }

  function decisionsTable(table, actions, decisions) {
    table.querySelector("thead").replaceChildren(el("tr", {}, [
      el("th", { scope: "col" }, ["Time"]),
      el("th", { scope: "col" }, ["Session"]),
      el("th", { scope: "col" }, ["Problem"]),
      el("th", { scope: "col" }, ["Before attempt"]),
      el("th", { scope: "col" }, ["Help chosen"]),
      el("th", { scope: "col" }, ["Other condition"]),
      ...actions.map((a) => el("th", { scope: "col", class: "num" }, [`Value: ${a}`])),
      el("th", { scope: "col" }, ["Reason"]),
    ]));
    fill(table.querySelector("tbody"), decisions.map((d) => el("tr", {}, [
      el("td", {}, [new Date(d.timestamp_ms).toLocaleTimeString()]),
      el("td", {}, [d.session_number]),
      el("td", {}, [d.problem_id || "–"]),
      el("td", {}, [d.attempt]),
      el("th", { scope: "row" }, [d.action]),
      el("td", {}, [d.alternative_action]),
      ...actions.map((a) => {
        const value = d.action_values[a];
        const chosen = a === d.action;
        return el("td", { class: chosen ? "num chosen" : "num" }, [
          value === undefined ? "–" : value.toFixed(2),
          chosen ? el("span", { class: "visually-hidden" }, [" (chosen)"]) : "",
        ]);
      }),
      el("td", {}, [d.reason]),
    ])));
  }

  // Stacked bands of P(knowledge level) over the points, and a line of P(engaged) below.
  function beliefChart(box, legend, table, data) {
    const points = data.points;
    const levels = data.knowledge_levels;
    const width = 760, left = 48, right = 16;
    const topY = 26, topH = 190, gap = 40, lowH = 90;
    const lowY = topY + topH + gap;
    const height = lowY + lowH + 34;
    const n = points.length;
    const x = (i) => left + (n <= 1 ? 0 : (i * (width - left - right)) / (n - 1));
    const latest = n ? points[n - 1] : null;
    const summary = latest
      ? `Latest belief: ${levels.map((k, i) => `${k} ${percent(latest.knowledge[i])}`).join(", ")}; engaged ${percent(latest.engaged)}.`
      : "No belief recorded yet.";

    const chart = svg("svg", {
      viewBox: `0 0 ${width} ${height}`, role: "img", "aria-labelledby": "belief-svg-title belief-svg-desc",
      "data-points": n,
    });
    chart.append(svg("title", { id: "belief-svg-title" }, "Belief over knowledge and engagement"));
    chart.append(svg("desc", { id: "belief-svg-desc" }, `${n} points. ${summary}`));

    for (const [y0, h, label] of [[topY, topH, "P(knowledge level)"], [lowY, lowH, "P(engaged)"]]) {
      for (const f of [0, 0.5, 1]) {
        const y = y0 + h * (1 - f);
        chart.append(svg("line", { class: "grid", x1: left, x2: width - right, y1: y, y2: y }));
        chart.append(svg("text", { x: left - 6, y: y + 4, "text-anchor": "end" }, f.toFixed(1)));
      }
      chart.append(svg("text", { x: left, y: y0 - 10 }, label));
    }

    if (n) {
      // Band k lies between the cumulative sums up to k and k+1: K0 at the bottom, the top level on top.
      const cumulative = points.map((p) => {
        const sums = [0];
        for (const value of p.knowledge) sums.push(sums[sums.length - 1] + value);
        return sums;
      });
      const single = n === 1;
      const xs = single ? [left, width - right] : points.map((_, i) => x(i));
      const at = (i) => (single ? 0 : i);
      levels.forEach((_, k) => {
        const upper = xs.map((px, i) => `${px},${topY + topH * (1 - cumulative[at(i)][k + 1])}`);
        const lower = xs.map((px, i) => `${px},${topY + topH * (1 - cumulative[at(i)][k])}`).reverse();
        chart.append(svg("polygon", { class: `k${Math.min(k, 3)} band`, points: [...upper, ...lower].join(" ") }));
      });
      const line = xs.map((px, i) => `${px},${lowY + lowH * (1 - points[at(i)].engaged)}`).join(" ");
      chart.append(svg("polyline", { class: "engaged", points: line }));
      points.forEach((p, i) => {
        if (p.kind !== "start") return;
        chart.append(svg("line", { class: "session-line", x1: x(i), x2: x(i), y1: topY, y2: lowY + lowH }));
        chart.append(svg("text", { x: x(i) + 3, y: height - 20 }, `session ${p.session_number}`));
      });
    }
    chart.append(svg("line", { class: "axis", x1: left, x2: width - right, y1: lowY + lowH, y2: lowY + lowH }));
    chart.append(svg("text", { x: width - right, y: height - 4, "text-anchor": "end" }, "session starts and attempts, in order →"));
    box.replaceChildren(chart);

    legend.replaceChildren(
      ...levels.map((k, i) => el("span", {}, [el("span", { class: `swatch k${Math.min(i, 3)}`, "aria-hidden": "true" }), k])),
      el("span", {}, [el("span", { class: "swatch engaged", "aria-hidden": "true" }), "engaged"]),
      el("span", { class: "muted" }, [summary]),
    );

    table.replaceChildren(
      el("caption", { class: "visually-hidden" }, ["Belief after each attempt"]),
      el("thead", {}, [el("tr", {}, [
        el("th", { scope: "col" }, ["#"]), el("th", { scope: "col" }, ["Session"]), el("th", { scope: "col" }, ["Point"]),
        ...levels.map((k) => el("th", { scope: "col", class: "num" }, [k])), el("th", { scope: "col", class: "num" }, ["Engaged"]),
      ])]),
      el("tbody", {}, points.map((p, i) => el("tr", {}, [
        el("th", { scope: "row" }, [i + 1]), el("td", {}, [p.session_number]),
        el("td", {}, [p.kind === "start" ? "session start" : "after attempt"]),
        ...p.knowledge.map((v) => el("td", { class: "num" }, [v.toFixed(3)])),
        el("td", { class: "num" }, [p.engaged.toFixed(3)]),
      ]))),
    );
  }

  function studentView(root) {
    const status = document.getElementById("student-status");
    const seconds = Number(root.dataset.refresh) || 5;
    poll(seconds, status, async () => {
      const [data, beliefs] = await Promise.all([getJSON(root.dataset.url), getJSON(root.dataset.beliefsUrl)]);
      studentNow(document.getElementById("student-now"), data);
      sessionsTable(document.querySelector("#sessions-table tbody"), data.sessions);
      decisionsTable(document.getElementById("decisions-table"), data.actions, data.decisions);
      beliefChart(document.getElementById("belief-chart"), document.getElementById("belief-legend"),
        document.getElementById("belief-table"), beliefs);
      status.textContent = `Updated ${new Date().toLocaleTimeString()}; refreshes every ${seconds} s.`;
    });
  }

  // --- forms -----------------------------------------------------------------------------

  // Show only the score box or the points table, whichever way of entering a test is chosen.
  function testEntry(fieldset) {
    const update = () => {
      const chosen = fieldset.querySelector('input[name="test_entry"]:checked');
      for (const part of fieldset.querySelectorAll("[data-for]")) {
        part.hidden = !chosen || part.dataset.for !== chosen.value;
      }
    };
    fieldset.addEventListener("change", update);
    update();
  }

  // The policy page: the fit or solve in the background, until it ends (then the page is
  // reloaded, to show the new fit or policy).
  function policyJob(section) {
    const status = document.getElementById("job-status");
    const bar = document.getElementById("job-progress");
    let wasRunning = !bar.hidden;
    const tick = async () => {
      let data;
      try {
        data = await getJSON(section.dataset.jobUrl);
      } catch (error) {
        status.textContent = error instanceof LoggedOut ? "Logged out: reload the page to log in again." : `Could not read the progress (${error.message}).`;
        return;
      }
      const job = data.job;
      if (job && job.running) {
        wasRunning = true;
        status.textContent = `${job.kind === "fit" ? "Fit" : "Solve"} (started by ${job.started_by}): ${job.message}`;
        bar.hidden = false;
        if (job.fraction === null) bar.removeAttribute("value"); else bar.value = job.fraction;
        setTimeout(tick, 1000);
      } else if (wasRunning) {
        window.location.reload();
      }
    };
    if (wasRunning) tick();
  }

  document.addEventListener("DOMContentLoaded", () => {
    const job = document.getElementById("policy-job");
    if (job) policyJob(job);
    const live = document.getElementById("live-sessions");
    if (live) liveSessions(live);
    const student = document.getElementById("student-live");
    if (student) studentView(student);
    document.querySelectorAll("[data-test-entry]").forEach(testEntry);
  });
})();
