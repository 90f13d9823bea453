/* The child's tablet: the question with its answer entry, the help panel, and the robot.
   Talks to /ws/tablet/{token} (messages documented in atpomdp.web.hub). Controls are disabled
   while the robot speaks and while an input waits for its reply. When a physical robot says an
   update (robot_speaks), the on-screen robot only captions it and the controls wait for the
   server's robot_done instead of the browser's speech.
   When a researcher has set a test, the question panel takes it instead: the long-division
   boxes (each entry is sent when the child leaves the box), the answer, next and skip. Test
   inputs go one at a time, in order, each with the position the last reply gave. */
(function () {
  "use strict";

  const Robot = window.AtpomdpRobot;
  const body = document.body;
  const $ = (id) => document.getElementById(id);
  const el = {
    connection: $("connection"),
    caption: $("caption"),
    startCard: $("start-card"),
    startText: $("start-text"),
    startButton: $("start-button"),
    goodbyeCard: $("goodbye-card"),
    againButton: $("again-button"),
    questionArea: $("question-area"),
    wordText: $("word-text"),
    expression: $("expression"),
    attemptInfo: $("attempt-info"),
    answerForm: $("answer-form"),
    answerInput: $("answer-input"),
    entryMessage: $("entry-message"),
    keypad: $("keypad"),
    enterKey: $("enter-key"),
    helpContent: $("help-content"),
    helpHeading: $("help-heading"),
    testArea: $("test-area"),
    testProgress: $("test-progress"),
    testWordText: $("test-word-text"),
    testExpression: $("test-expression"),
    testWorking: $("test-working"),
    testForm: $("test-answer-form"),
    testAnswer: $("test-answer-input"),
    testMessage: $("test-message"),
    testNext: $("test-next"),
    testSkip: $("test-skip"),
  };
  const keys = Array.from(el.keypad.querySelectorAll(".key"));
  const REPLY_TIMEOUT_MS = 15000;
  //: The smallest scale a long-division grid is drawn at: its 1.6rem digits at 16 px.
  const GRID_MIN_SCALE = 0.625;
  //: A socket that has said nothing for this long (pings are answered) is given up and reopened.
  const SILENCE_MS = 60000;
  //: What the child reads when the server could not take an input (never the server's own words).
  const CHILD_ERRORS = {
    server_error: "The tutor could not take that just now. Please try again.",
    no_session: "This session has finished.",
    default: "That didn't work. Please try again.",
  };
  const BOX_NAMES = {
    quotient: "the next digit of the answer",
    product: "the number you get when you multiply",
    difference: "what is left when you subtract",
    "bring-down": "the digit you bring down",
  };

  const state = {
    online: false,
    lastMessageAt: Date.now(),
    mode: "idle", // idle | answer | tutorial | break | test | goodbye | invalid-link
    view: null,
    position: null,
    waiting: false,
    waitTimer: null,
    robotSpeaks: false, // a physical robot says the current update
    robotSeq: null, // the update whose robot_done has not come yet
    answerableSince: null,
    revealed: new Set(), // worked-example boxes filled so far
    hiddenCell: null, // tic-tac-toe cell the robot plays once it has said so
    lastCellSent: null,
    lastHelp: null,
    test: null, // the test view while the child takes a test
    testOutbox: [], // test inputs not sent yet, in order
    testInFlight: null, // the test input waiting for its reply
    testTimer: null,
    testFocusNext: false, // focus the first empty box once the robot has finished speaking
    lastTestInput: null, // the test box or answer field the keypad types into
    sentEntries: {}, // box id -> the text sent (or saved) for the current question
    lastSent: null, // the last input sent (not a test input), sent again after a "waiting" error
  };

  const speaker = new Robot.Speaker(document.querySelector(".robot-area .robot"), el.caption, {
    msPerChar: body.dataset.captionMsPerChar,
    minMs: body.dataset.captionMinMs,
    onBusy: updateControls,
    onIdle: updateControls,
  });
  Robot.bindVoiceToggle($("voice-toggle"), speaker);

  const socket = Robot.connect("/ws/tablet/" + encodeURIComponent(body.dataset.token), {
    open() {
      state.online = true;
      Robot.setConnection(el.connection, true, "Connected");
      updateControls();
    },
    message(message) {
      state.lastMessageAt = Date.now();
      onMessage(message);
    },
    close(event, final) {
      state.online = false;
      stopWaiting();
      state.robotSeq = null;
      state.testOutbox = []; // the server's state comes back on reconnecting
      state.testInFlight = null;
      speaker.interrupt();
      if (final) {
        state.mode = "invalid-link";
        Robot.setConnection(el.connection, false, "This tablet link is not valid. Ask your teacher for your join code.");
      } else {
        Robot.setConnection(el.connection, false, "Reconnecting…");
      }
      updateControls();
    },
  });

  // --- messages from the server ---------------------------------------------------------

  function onMessage(message) {
    if (message.type === "update") onUpdate(message);
    else if (message.type === "error") onError(message);
    else if (message.type === "robot_done" && message.seq === state.robotSeq) {
      state.robotSeq = null;
      updateControls();
    }
  }

  function onError(message) {
    if (message.code === "waiting") {
      onDatabaseWaiting(message);
      return;
    }
    if (state.mode === "test" || state.testInFlight) {
      onTestError(message);
      return;
    }
    stopWaiting();
    if (message.code === "stale") return; // an update with the current state comes with it
    if (message.code === "unknown_token") return;
    el.entryMessage.textContent = CHILD_ERRORS[message.code] || CHILD_ERRORS.default;
    updateControls();
  }

  // The server could not store the last input (its database is unreachable or full): nothing
  // was saved, so the tablet shows that it is waiting and sends the same input again.
  function onDatabaseWaiting(message) {
    Robot.setConnection(el.connection, false, message.message);
    const retryMs = 1000 * (message.retry_after_s || 2);
    if (state.testInFlight) {
      clearTimeout(state.testTimer);
      state.testOutbox.unshift(state.testInFlight);
      state.testInFlight = null;
      setTimeout(pumpTest, retryMs);
      return;
    }
    const again = state.lastSent;
    clearTimeout(state.waitTimer);
    state.waiting = true;
    updateControls();
    state.waitTimer = setTimeout(() => {
      if (again && state.online) send(again);
      else { state.waiting = false; updateControls(); }
    }, retryMs);
  }

  function onUpdate(message) {
    if (state.online) Robot.setConnection(el.connection, true, "Connected");
    if (message.event === "test") {
      onTestUpdate(message);
      return;
    }
    stopWaiting();
    const moved = message.position !== state.position;
    if (moved || message.event === "resumed" || message.event === "connected" || message.event === "started") {
      state.answerableSince = null;
    }
    state.position = message.position;
    state.view = message.view;
    if (message.kind !== "invalid") el.entryMessage.textContent = "";
    render(message);
    fitGrids();
    state.robotSpeaks = Boolean(message.robot_speaks);
    state.robotSeq = state.robotSpeaks ? message.seq : null;
    speaker.muted = state.robotSpeaks;
    speaker.say(message.utterances, (utterance) => onSaid(utterance));
    updateControls();
  }

  function onSaid(utterance) {
    if (Array.isArray(utterance.fills)) {
      for (const id of utterance.fills) {
        state.revealed.add(id);
        const box = el.helpContent.querySelector('[data-box="' + id + '"]');
        if (box) fillBox(box, Number(box.dataset.value), "just-filled");
        if (box) keepInView(el.helpContent, box);
      }
    }
    if (typeof utterance.reveal_cell === "number" && state.hiddenCell === utterance.reveal_cell) {
      const cell = el.helpContent.querySelector('[data-cell="' + utterance.reveal_cell + '"]');
      state.hiddenCell = null;
      if (cell) markCell(cell, "O", true);
    }
  }

  // --- rendering ------------------------------------------------------------------------

  function render(message) {
    const view = message.view;
    const active = message.session_active && view && view.problem;
    leaveTest();
    el.startCard.hidden = true;
    el.goodbyeCard.hidden = true;
    el.questionArea.hidden = !active;
    if (!active) {
      el.keypad.hidden = true;
      if (message.event === "ended" || message.event === "stopped" || message.just_ended) {
        state.mode = "goodbye";
        el.goodbyeCard.hidden = false;
        const next = (message.sessions_completed || 0) + 1;
        el.againButton.textContent = "Start session " + next;
      } else {
        state.mode = "idle";
        const done = message.sessions_completed || 0;
        el.startText.textContent = done > 0
          ? "Welcome back! Ready for session " + (done + 1) + "?"
          : "Hello! Are you ready to do some division?";
        el.startButton.textContent = done > 0 ? "Start session " + (done + 1) : "Start";
        el.startCard.hidden = false;
      }
      renderHelp(null, message);
      return;
    }
    el.keypad.hidden = false;
    const problem = view.problem;
    el.wordText.hidden = !problem.word_text;
    el.wordText.textContent = problem.word_text || "";
    el.expression.textContent = problem.dividend + " ÷ " + problem.divisor;
    el.expression.setAttribute("aria-label", problem.dividend + " divided by " + problem.divisor);
    el.attemptInfo.textContent = "Try " + view.attempt + " of 3";
    if (message.kind !== "invalid") el.answerInput.value = "";
    const help = view.help;
    if (view.phase === "help" && help) state.mode = help.action === "break" ? "break" : "tutorial";
    else state.mode = "answer";
    renderHelp(help, message);
  }

  /** Shrink a long-division grid that is taller or wider than the room its panel has left,
   *  so the whole structure stays on screen (large layouts on small tablets), but never below
   *  GRID_MIN_SCALE (its digits stay at 16 px), and a grid the child types into not at all (its
   *  boxes stay 44-px touch targets). A grid that still does not fit scrolls up and down inside
   *  the help panel (never the page, never sideways), kept on the box being filled. */
  function fitGrids() {
    const content = el.helpContent;
    content.classList.remove("is-scrolling");
    for (const grid of content.querySelectorAll(".division")) {
      grid.style.transform = "";
      grid.style.marginBottom = "";
      const panel = grid.closest(".panel");
      const style = getComputedStyle(panel);
      const bottom = panel.getBoundingClientRect().bottom - parseFloat(style.paddingBottom) - parseFloat(style.borderBottomWidth);
      const room = bottom - grid.getBoundingClientRect().top - 8;
      const width = panel.clientWidth - parseFloat(style.paddingLeft) - parseFloat(style.paddingRight);
      const fit = Math.min(1, room / grid.offsetHeight, width / grid.offsetWidth);
      const least = grid.querySelector(".box-input") ? 1 : GRID_MIN_SCALE;
      const scale = Math.max(fit, least);
      if (scale < 1) {
        grid.style.transform = "scale(" + scale.toFixed(3) + ")";
        grid.style.marginBottom = (-(1 - scale) * grid.offsetHeight).toFixed(1) + "px";
      }
      if (fit < least) {
        content.classList.add("is-scrolling");
        const narrated = grid.querySelectorAll(".box--just-filled");
        keepInView(content, grid.querySelector(".box--current") || narrated[narrated.length - 1]);
      }
    }
  }

  /** Scroll ``container`` (not the page) just enough that ``node`` is inside it. */
  function keepInView(container, node) {
    if (!node || !container.classList.contains("is-scrolling")) return;
    const box = node.getBoundingClientRect();
    const view = container.getBoundingClientRect();
    if (box.bottom > view.bottom) container.scrollTop += box.bottom - view.bottom + 8;
    else if (box.top < view.top) container.scrollTop -= view.top - box.top + 8;
  }
  window.addEventListener("resize", () => window.requestAnimationFrame(fitGrids));

  function clear(node) {
    while (node.firstChild) node.removeChild(node.firstChild);
  }

  function make(tag, className, text) {
    const node = document.createElement(tag);
    if (className) node.className = className;
    if (text !== undefined) node.textContent = text;
    return node;
  }

  function renderSolution(panel, solution) {
    panel.appendChild(make("h3", "help-title", "The answer: " + solution.dividend + " ÷ " + solution.divisor + " = " + solution.answer));
    state.revealed = new Set(solution.layout.boxes.map((b) => b.id));
    panel.appendChild(divisionGrid(solution.layout, { mode: "reveal" }));
  }

  function renderHelp(help, message) {
    const panel = el.helpContent;
    const previous = state.lastHelp;
    state.lastHelp = help;
    clear(panel);
    if (!help && message && message.solution) {
      renderSolution(panel, message.solution);
      return;
    }
    if (!help) {
      const feedback = message && message.feedback;
      if (previous && feedback && previous.action === "break" && feedback.data && feedback.data.result) {
        renderFinalBoard(panel, previous.view, feedback.data);
        return;
      }
      if (previous && feedback && previous.action === "interactive-tutorial" && feedback.data && feedback.data.box) {
        renderFinalTutorial(panel, previous.view, feedback.data);
        return;
      }
      panel.appendChild(make("p", "muted", "When the robot has help for you, it shows up here."));
      return;
    }
    const view = help.view;
    switch (help.action) {
      case "no-action":
        panel.appendChild(make("p", "help-text", "Have another go! You can do it."));
        break;
      case "think-aloud":
        panel.appendChild(make("h3", "help-title", "Think out loud"));
        panel.appendChild(make("p", "help-text", view.prompt));
        break;
      case "hint":
        panel.appendChild(make("h3", "help-title", "Hint"));
        panel.appendChild(make("p", "help-text", view.text));
        if (view.layout) panel.appendChild(divisionGrid(view.layout, { mode: "empty" }));
        break;
      case "worked-example": {
        panel.appendChild(make("h3", "help-title", "Watch: " + view.example.dividend + " ÷ " + view.example.divisor));
        const narrated = message.utterances.some((u) => Array.isArray(u.fills));
        state.revealed = new Set(narrated ? [] : view.layout.boxes.map((b) => b.id));
        panel.appendChild(divisionGrid(view.layout, { mode: "reveal" }));
        break;
      }
      case "interactive-tutorial":
        panel.appendChild(make("h3", "help-title", "Let's solve one together: " + view.example.dividend + " ÷ " + view.example.divisor));
        panel.appendChild(divisionGrid(view.layout, { mode: "tutorial", current: view.current_box }));
        break;
      case "break":
        panel.appendChild(make("h3", "help-title", "Tic-tac-toe break"));
        panel.appendChild(ticTacToe(view, message));
        break;
      default:
        panel.appendChild(make("p", "muted", "The robot is helping you."));
    }
  }

  function divisionGrid(layout, options) {
    const grid = make("div", "division");
    grid.setAttribute("role", "group");
    grid.setAttribute("aria-label", "Long-division boxes for " + layout.dividend + " divided by " + layout.divisor);
    grid.style.gridTemplateColumns = "auto repeat(" + layout.n_columns + ", var(--cell))";
    grid.style.gridTemplateRows = "repeat(" + layout.n_rows + ", auto)";
    const divisor = make("div", "cell divisor", String(layout.divisor));
    place(divisor, 2, 1, 1);
    grid.appendChild(divisor);
    String(layout.dividend).split("").forEach((digit, column) => {
      const cell = make("div", "cell dividend-digit", digit);
      place(cell, 2, column + 2, 1);
      grid.appendChild(cell);
    });
    for (const box of layout.boxes) grid.appendChild(boxElement(box, options));
    return grid;
  }

  function place(node, row, column, span) {
    node.style.gridRow = String(row);
    node.style.gridColumn = column + " / span " + span;
  }

  function boxElement(box, options) {
    const node = make("div", "box box--" + box.kind);
    node.dataset.box = box.id;
    place(node, box.row + 1, box.column - box.width + 1 + 2, box.width);
    if (options.mode === "reveal") {
      node.dataset.value = String(box.value);
      if (state.revealed.has(box.id)) fillBox(node, box.value, null);
    } else if (options.mode === "test") {
      node.classList.add("box--test");
      node.appendChild(testBoxInput(box, options.entries[box.id]));
    } else if (options.mode === "tutorial") {
      if (box.value !== null && box.value !== undefined) {
        fillBox(node, box.value, box.filled_by);
      } else if (box.id === options.current) {
        node.classList.add("box--current");
        node.appendChild(boxForm(box));
      }
    }
    return node;
  }

  function fillBox(node, value, how) {
    clear(node);
    node.classList.add("box--filled");
    if (how) node.classList.add("box--" + how);
    for (const digit of String(value)) node.appendChild(make("span", "digit", digit));
  }

  function boxForm(box) {
    const form = make("form", "box-form");
    const input = make("input", "box-input");
    input.id = "box-input";
    input.setAttribute("inputmode", "none");
    input.setAttribute("autocomplete", "off");
    input.setAttribute("maxlength", String(Math.max(2, box.width + 1)));
    input.setAttribute("aria-label", "Box to fill: " + (BOX_NAMES[box.kind] || box.kind));
    input.disabled = true;
    input.addEventListener("keydown", (event) => allowKeys(event, /^[0-9]$/));
    form.appendChild(input);
    form.addEventListener("submit", (event) => {
      event.preventDefault();
      submitActive();
    });
    return form;
  }

  function renderFinalTutorial(panel, view, data) {
    const layout = JSON.parse(JSON.stringify(view.layout));
    for (const box of layout.boxes) {
      if (box.id === data.box) {
        box.value = data.expected;
        box.filled_by = data.filled_by || "robot";
      }
    }
    panel.appendChild(make("h3", "help-title", "All done: " + view.example.dividend + " ÷ " + view.example.divisor));
    panel.appendChild(divisionGrid(layout, { mode: "tutorial", current: null }));
  }

  const RESULT_TEXT = { child: "You won!", robot: "The robot won this time!", draw: "It's a draw!" };

  function ticTacToe(view, message) {
    const wrapper = make("div", "ttt-wrapper");
    const board = make("div", "ttt");
    board.setAttribute("role", "group");
    board.setAttribute("aria-label", "Tic-tac-toe board. You are X.");
    const reveal = message.utterances.find((u) => typeof u.reveal_cell === "number");
    state.hiddenCell = reveal ? reveal.reveal_cell : null;
    view.cells.forEach((mark, index) => {
      const cell = make("button", "ttt-cell");
      cell.type = "button";
      cell.dataset.cell = String(index);
      const shown = index === state.hiddenCell ? null : mark;
      markCell(cell, shown, false);
      cell.addEventListener("click", () => {
        if (cell.disabled) return;
        state.lastCellSent = index;
        send({ type: "help", value: String(index), position: state.position });
      });
      board.appendChild(cell);
    });
    wrapper.appendChild(board);
    return wrapper;
  }

  function renderFinalBoard(panel, view, data) {
    const cells = view.cells.slice();
    if (state.lastCellSent !== null) cells[state.lastCellSent] = "X";
    if (typeof data.robot_move === "number") cells[data.robot_move] = "O";
    panel.appendChild(make("h3", "help-title", "Tic-tac-toe break"));
    const board = make("div", "ttt");
    board.setAttribute("role", "group");
    board.setAttribute("aria-label", "Tic-tac-toe board, game over");
    cells.forEach((mark, index) => {
      const cell = make("button", "ttt-cell");
      cell.type = "button";
      cell.dataset.cell = String(index);
      markCell(cell, mark, false);
      cell.disabled = true;
      board.appendChild(cell);
    });
    panel.appendChild(board);
    panel.appendChild(make("p", "ttt-result", RESULT_TEXT[data.result] || ""));
  }

  function markCell(cell, mark, isNew) {
    const index = Number(cell.dataset.cell);
    const row = Math.floor(index / 3) + 1;
    const column = (index % 3) + 1;
    cell.textContent = mark || "";
    cell.dataset.mark = mark || "";
    cell.classList.toggle("is-x", mark === "X");
    cell.classList.toggle("is-o", mark === "O");
    if (isNew) cell.classList.add("is-new");
    cell.setAttribute("aria-label", "Row " + row + ", column " + column + ": " + (mark ? mark : "empty"));
    if (mark) cell.disabled = true;
  }

  // --- the test -------------------------------------------------------------------------

  function onTestUpdate(message) {
    clearTimeout(state.testTimer);
    state.testInFlight = null;
    if (!state.testOutbox.length) stopWaiting();
    state.position = message.position;
    renderTest(message);
    fitGrids();
    speaker.say(message.utterances);
    pumpTest();
    updateControls();
  }

  function onTestError(message) {
    clearTimeout(state.testTimer);
    const failed = state.testInFlight;
    state.testInFlight = null;
    if (message.code === "stale" || message.code === "no_test") {
      state.testOutbox = []; // an update with the current state comes with it
      stopWaiting();
    } else {
      el.testMessage.textContent = message.message;
      if (failed && failed.type === "test_box") delete state.sentEntries[failed.box];
      if (!state.testOutbox.length) stopWaiting();
    }
    pumpTest();
    updateControls();
  }

  function renderTest(message) {
    const test = message.test;
    const previous = state.test;
    state.test = test;
    el.startCard.hidden = true;
    el.goodbyeCard.hidden = true;
    el.questionArea.hidden = true;
    el.enterKey.textContent = "Next box";
    el.helpHeading.textContent = "Your working"; // no help in a test: the panel holds the child's boxes
    state.lastHelp = null;
    if (el.testWorking.parentNode !== el.helpContent) { // rebuilt only when the test begins: moving the boxes would lose the focus
      clear(el.helpContent);
      el.helpContent.appendChild(make("p", "help-text", "A little test: the robot doesn't help this time. Show your working in the boxes, then type your answer."));
      el.helpContent.appendChild(el.testWorking); // the boxes beside the answer and keypad
    }
    if (message.kind === "test_pending") {
      state.mode = "idle";
      el.testArea.hidden = true;
      el.keypad.hidden = true;
      el.startText.textContent = (test.kind === "pretest" ? "Before we start, let's see what you know!" : "Let's see what you know now!")
        + " A little test of " + test.n_questions + " questions.";
      el.startButton.textContent = "Start the test";
      el.startCard.hidden = false;
      return;
    }
    if (test.finished) {
      state.mode = "goodbye";
      el.testArea.hidden = true;
      el.keypad.hidden = true;
      el.goodbyeCard.hidden = false;
      return;
    }
    state.mode = "test";
    el.testArea.hidden = false;
    el.keypad.hidden = false;
    state.sentEntries = Object.assign({}, test.entries);
    const sameQuestion = message.kind === "test_input" && previous && !previous.finished && previous.question_number === test.question_number;
    if (sameQuestion && el.testWorking.firstChild) return; // keep what the child is typing
    const question = test.question;
    el.testProgress.textContent = "Question " + test.question_number + " of " + test.n_questions;
    el.testWordText.hidden = !question.word_text;
    el.testWordText.textContent = question.word_text || "";
    el.testExpression.textContent = question.dividend + " ÷ " + question.divisor;
    el.testExpression.setAttribute("aria-label", question.dividend + " divided by " + question.divisor);
    clear(el.testWorking);
    el.testWorking.appendChild(divisionGrid(test.layout, { mode: "test", entries: test.entries }));
    el.testAnswer.value = "";
    el.testMessage.textContent = "";
    state.lastTestInput = null;
    state.testFocusNext = true;
  }

  function leaveTest() {
    state.test = null;
    state.testOutbox = [];
    state.testInFlight = null;
    state.lastTestInput = null;
    el.testArea.hidden = true;
    clear(el.testWorking);
    el.enterKey.textContent = "Check";
    el.helpHeading.textContent = "Help";
  }

  function testBoxInput(box, text) {
    const input = make("input", "box-input test-box-input");
    input.id = "test-box-" + box.id;
    input.dataset.box = box.id;
    input.value = text || "";
    input.setAttribute("inputmode", "none");
    input.setAttribute("autocomplete", "off");
    input.setAttribute("maxlength", "6");
    input.setAttribute("aria-label", "Step " + (box.step + 1) + ": " + (BOX_NAMES[box.kind] || box.kind));
    input.disabled = true;
    input.addEventListener("keydown", (event) => {
      if (event.key === "Enter") {
        event.preventDefault();
        commitBox(input);
        focusAfter(input);
        return;
      }
      allowKeys(event, /^[0-9]$/);
    });
    input.addEventListener("change", () => commitBox(input));
    input.addEventListener("focus", () => noteTestFocus(input));
    return input;
  }

  function testBoxes() {
    return Array.from(el.testWorking.querySelectorAll(".test-box-input"));
  }

  function noteTestFocus(input) {
    const last = state.lastTestInput;
    if (last && last !== input && last.dataset.box) commitBox(last); // typed on the keypad
    state.lastTestInput = input;
    updateControls();
  }

  function focusAfter(input) {
    const boxes = testBoxes();
    const next = boxes[boxes.indexOf(input) + 1];
    (next || el.testAnswer).focus();
  }

  function commitBox(input) {
    if (state.mode !== "test" || !state.test || !input.dataset.box) return;
    const text = input.value.trim();
    if ((state.sentEntries[input.dataset.box] || "") === text) return;
    state.sentEntries[input.dataset.box] = text;
    queueTest({ type: "test_box", box: input.dataset.box, value: text });
  }

  function queueTest(message) {
    message.question = state.test.question_number;
    state.testOutbox.push(message);
    pumpTest();
  }

  function pumpTest() {
    if (state.testInFlight || !state.testOutbox.length || !state.online) return;
    const message = Object.assign({}, state.testOutbox[0], { position: state.position });
    if (!socket.send(message)) return;
    state.testInFlight = state.testOutbox.shift();
    clearTimeout(state.testTimer);
    state.testTimer = setTimeout(() => {
      socket.restart(); // no reply: reopen the connection (see send)
    }, REPLY_TIMEOUT_MS);
  }

  function finishTestQuestion(skip) {
    if (!canAct() || state.mode !== "test") return;
    for (const box of testBoxes()) commitBox(box);
    const text = el.testAnswer.value.trim();
    if (!skip && !text) {
      el.testMessage.textContent = "Type your answer first, or choose Skip.";
      el.testAnswer.focus();
      return;
    }
    el.testMessage.textContent = "";
    queueTest(skip ? { type: "test_skip" } : { type: "test_answer", text: text });
    state.waiting = true; // until the next question comes
    updateControls();
  }

  // --- controls -------------------------------------------------------------------------

  function canAct() {
    const robotFinished = state.robotSpeaks ? state.robotSeq === null : !speaker.busy;
    return state.online && robotFinished && !state.waiting;
  }

  function updateControls() {
    const ready = canAct();
    const mode = state.mode;
    el.startButton.disabled = !(state.online && !state.waiting && mode === "idle");
    el.againButton.disabled = !(state.online && !state.waiting && mode === "goodbye" && !speaker.busy);
    el.answerInput.disabled = !(ready && mode === "answer");
    const boxInput = $("box-input");
    if (boxInput) boxInput.disabled = !(ready && mode === "tutorial");
    const testReady = ready && mode === "test";
    for (const input of [el.testAnswer, el.testNext, el.testSkip, ...testBoxes()]) input.disabled = !testReady;
    const onAnswer = state.lastTestInput === el.testAnswer;
    for (const key of keys) {
      const isR = key.dataset.key === "R";
      const isEnter = key === el.enterKey;
      key.disabled = !ready || !(mode === "answer" || (mode === "tutorial" && !isR) || (mode === "test" && (isEnter ? !onAnswer : !isR || onAnswer)));
    }
    const view = state.view && state.view.help && state.view.help.view;
    for (const cell of el.helpContent.querySelectorAll(".ttt-cell")) {
      const index = Number(cell.dataset.cell);
      const legal = mode === "break" && view && view.turn === "child" && view.legal_moves.includes(index);
      cell.disabled = !(ready && legal && !cell.dataset.mark && index !== state.hiddenCell);
    }
    if (testReady && state.testFocusNext) {
      state.testFocusNext = false;
      const empty = testBoxes().find((input) => !input.value);
      (empty || el.testAnswer).focus();
    } else if (ready && mode === "answer") {
      if (state.answerableSince === null) {
        state.answerableSince = performance.now();
        el.answerInput.focus();
      }
    } else if (ready && mode === "tutorial" && boxInput && document.activeElement !== boxInput) {
      boxInput.focus();
    } else if (ready && mode === "break" && !el.helpContent.contains(document.activeElement)) {
      const first = el.helpContent.querySelector(".ttt-cell:not(:disabled)");
      if (first) first.focus();
    } else if (mode === "idle" && !el.startButton.disabled && document.activeElement === document.body) {
      el.startButton.focus();
    }
  }

  function send(message) {
    state.lastSent = message;
    if (!socket.send(message)) {
      el.entryMessage.textContent = "Not connected right now. Wait a moment and try again.";
      return false;
    }
    state.waiting = true;
    clearTimeout(state.waitTimer);
    state.waitTimer = setTimeout(() => {
      // No reply: the connection is broken even if it looks open. Reopen it; the controls
      // stay off until the server says where the session stands.
      socket.restart();
    }, REPLY_TIMEOUT_MS);
    updateControls();
    return true;
  }

  function stopWaiting() {
    state.waiting = false;
    clearTimeout(state.waitTimer);
  }

  function activeEntry() {
    if (state.mode === "answer") return el.answerInput;
    if (state.mode === "tutorial") return $("box-input");
    if (state.mode === "test" && state.lastTestInput && document.contains(state.lastTestInput)) return state.lastTestInput;
    return null;
  }

  function submitActive() {
    if (!canAct()) return;
    const entry = activeEntry();
    if (!entry) return;
    const text = entry.value.trim();
    if (!text) {
      el.entryMessage.textContent = state.mode === "answer" ? "Type your answer first." : "Type a number for this box first.";
      entry.focus();
      return;
    }
    el.entryMessage.textContent = "";
    if (state.mode === "answer") {
      const since = state.answerableSince === null ? performance.now() : state.answerableSince;
      const seconds = Math.max(0, (performance.now() - since) / 1000);
      send({ type: "answer", text: text, seconds: Math.round(seconds * 1000) / 1000, position: state.position });
    } else {
      send({ type: "help", value: text, position: state.position });
    }
  }

  function allowKeys(event, pattern) {
    const passThrough = ["Backspace", "Delete", "ArrowLeft", "ArrowRight", "Home", "End", "Tab", "Enter", " "];
    if (event.ctrlKey || event.metaKey || event.altKey) return;
    if (passThrough.includes(event.key) || pattern.test(event.key)) return;
    event.preventDefault();
  }

  function pressKey(key) {
    if (!canAct()) return;
    const entry = activeEntry();
    if (!entry) return;
    if (state.mode === "test" && key === "Enter") {
      if (entry === el.testAnswer) finishTestQuestion(false);
      else {
        commitBox(entry);
        focusAfter(entry);
      }
      return;
    }
    if (state.mode === "test" && key === "R" && entry !== el.testAnswer) return;
    if (key === "Enter") {
      submitActive();
      return;
    }
    if (key === "Backspace") entry.value = entry.value.slice(0, -1);
    else if (entry.value.length < Number(entry.getAttribute("maxlength") || 20)) {
      entry.value += key === "R" ? (entry.value && !entry.value.endsWith(" ") ? " R " : "R ") : key;
    }
    entry.focus();
  }

  el.answerInput.addEventListener("keydown", (event) => allowKeys(event, /^[0-9rR]$/));
  el.answerInput.addEventListener("input", () => {
    const upper = el.answerInput.value.toUpperCase();
    if (upper !== el.answerInput.value) el.answerInput.value = upper;
  });
  el.answerForm.addEventListener("submit", (event) => {
    event.preventDefault();
    submitActive();
  });
  el.testAnswer.addEventListener("keydown", (event) => allowKeys(event, /^[0-9rR]$/));
  el.testAnswer.addEventListener("input", () => {
    const upper = el.testAnswer.value.toUpperCase();
    if (upper !== el.testAnswer.value) el.testAnswer.value = upper;
  });
  el.testAnswer.addEventListener("focus", () => noteTestFocus(el.testAnswer));
  el.testForm.addEventListener("submit", (event) => {
    event.preventDefault();
    finishTestQuestion(false);
  });
  el.testSkip.addEventListener("click", () => finishTestQuestion(true));
  for (const key of keys) key.addEventListener("click", () => pressKey(key.dataset.key));
  el.startButton.addEventListener("click", () => {
    if (!el.startButton.disabled) send({ type: "start" });
  });
  el.againButton.addEventListener("click", () => {
    if (!el.againButton.disabled) send({ type: "start" });
  });
  setInterval(() => {
    if (!state.online) return;
    if (Date.now() - state.lastMessageAt > SILENCE_MS) socket.restart();
    else socket.send({ type: "ping" });
  }, 25000);
})();
