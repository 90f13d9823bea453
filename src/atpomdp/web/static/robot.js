/* The on-screen robot: speaks utterances one after another (speech synthesis where the browser
   has a voice, captions always), animates gestures, and reconnects its websocket with backoff.
   Shared by the tablet page (tablet.js) and the full-screen robot page (below). */
(function () {
  "use strict";

  const VOICE_KEY = "atpomdp.voice";
  const GESTURES = ["wave", "nod", "point", "think", "celebrate"];

  function readVoicePreference() {
    try {
      return window.localStorage.getItem(VOICE_KEY) !== "off";
    } catch (error) {
      return true;
    }
  }

  function writeVoicePreference(on) {
    try {
      window.localStorage.setItem(VOICE_KEY, on ? "on" : "off");
    } catch (error) {
      /* private mode: the choice lasts for this page only */
    }
  }

  /** Wire a toggle button (aria-pressed) to the robot voice preference. */
  function bindVoiceToggle(button, speaker) {
    if (!button) return;
    const show = () => {
      const on = speaker.voiceOn;
      button.setAttribute("aria-pressed", on ? "true" : "false");
      button.textContent = on ? "Robot voice: on" : "Robot voice: off";
    };
    button.addEventListener("click", () => {
      speaker.voiceOn = !speaker.voiceOn;
      writeVoicePreference(speaker.voiceOn);
      if (!speaker.voiceOn && window.speechSynthesis) window.speechSynthesis.cancel();
      show();
    });
    show();
  }

  function speechAvailable() {
    return Boolean(window.speechSynthesis && typeof window.SpeechSynthesisUtterance === "function"
      && window.speechSynthesis.getVoices().length > 0);
  }

  /**
   * Says utterances in order. Each one is captioned; it is spoken when the browser has a voice
   * (and the voice is on), otherwise the caption stays for a time that grows with its length.
   * `busy` is true from the first queued utterance until the last one has been said.
   */
  class Speaker {
    constructor(svg, caption, options) {
      this.svg = svg;
      this.caption = caption;
      this.msPerChar = Number(options.msPerChar);
      this.minMs = Number(options.minMs);
      this.voiceOn = readVoicePreference();
      this.muted = false; // captions only: a physical robot says these utterances
      this.onIdle = options.onIdle || (() => {});
      this.onBusy = options.onBusy || (() => {});
      this.pending = 0;
      this.generation = 0;
      this.chain = Promise.resolve();
      this.finishCurrent = null;
      if (window.speechSynthesis && typeof window.speechSynthesis.getVoices === "function") {
        window.speechSynthesis.getVoices(); // starts loading the voice list in some browsers
      }
    }

    get busy() {
      return this.pending > 0;
    }

    /** Queue `utterances`; `onSaid(utterance, index)` runs after each has been said. */
    say(utterances, onSaid) {
      const list = Array.isArray(utterances) ? utterances : [];
      if (!list.length) return Promise.resolve();
      const generation = this.generation;
      this.pending += 1;
      if (this.pending === 1) this.onBusy();
      this.chain = this.chain
        .then(async () => {
          for (let i = 0; i < list.length; i += 1) {
            if (generation !== this.generation) return;
            await this.speakOne(list[i]);
            if (generation === this.generation && onSaid) onSaid(list[i], i);
          }
        })
        .catch(() => {})
        .finally(() => {
          this.pending -= 1;
          if (this.pending === 0) this.onIdle();
        });
      return this.chain;
    }

    /** Drop everything queued and stop talking (the connection went away). */
    interrupt() {
      this.generation += 1;
      if (window.speechSynthesis) window.speechSynthesis.cancel();
      if (this.finishCurrent) this.finishCurrent();
    }

    estimateMs(text) {
      return Math.max(this.minMs, text.length * this.msPerChar);
    }

    speakOne(utterance) {
      const text = String(utterance.text || "");
      return new Promise((resolve) => {
        let done = false;
        let timer = null;
        const finish = () => {
          if (done) return;
          done = true;
          clearTimeout(timer);
          this.finishCurrent = null;
          this.showSpeaking(false, null);
          resolve();
        };
        this.finishCurrent = finish;
        this.caption.textContent = text;
        this.showSpeaking(true, utterance.gesture);
        const estimate = this.estimateMs(text);
        timer = setTimeout(finish, estimate);
        if (this.voiceOn && !this.muted && speechAvailable() && text) {
          const spoken = new window.SpeechSynthesisUtterance(text);
          spoken.rate = 0.95;
          spoken.pitch = 1.15;
          spoken.onstart = () => {
            clearTimeout(timer);
            timer = setTimeout(finish, estimate * 4 + 5000); // in case "end" never comes
          };
          spoken.onend = finish;
          spoken.onerror = finish;
          window.speechSynthesis.speak(spoken);
        }
      });
    }

    showSpeaking(speaking, gesture) {
      if (!this.svg) return;
      this.svg.classList.toggle("is-speaking", speaking);
      for (const name of GESTURES) this.svg.classList.remove("gesture-" + name);
      if (speaking && gesture && GESTURES.includes(gesture)) this.svg.classList.add("gesture-" + gesture);
    }
  }

  /**
   * A websocket that reconnects after drops with exponential backoff (0.4 s doubling to 10 s,
   * with jitter). Close code 4404 (unknown token or key) is final.
   */
  function connect(path, handlers) {
    let attempt = 0;
    let socket = null;
    let stopped = false;
    let retryTimer = null;
    const url = (window.location.protocol === "https:" ? "wss://" : "ws://") + window.location.host + path;

    function open() {
      retryTimer = null;
      const mine = new WebSocket(url);
      socket = mine;
      mine.addEventListener("open", () => {
        if (socket !== mine) return;
        attempt = 0;
        if (handlers.open) handlers.open();
      });
      mine.addEventListener("message", (event) => {
        if (socket !== mine) return;
        let message;
        try {
          message = JSON.parse(event.data);
        } catch (error) {
          return;
        }
        handlers.message(message);
      });
      mine.addEventListener("close", (event) => {
        if (socket !== mine) return; // a socket given up by restart(): its successor is open
        const final = stopped || event.code === 4404;
        if (handlers.close) handlers.close(event, final);
        if (final) return;
        const delay = Math.min(10000, 400 * Math.pow(2, attempt)) * (0.75 + Math.random() * 0.5);
        attempt += 1;
        retryTimer = setTimeout(open, delay);
      });
    }

    window.addEventListener("online", () => {
      if (retryTimer !== null) {
        clearTimeout(retryTimer);
        open();
      }
    });
    open();
    return {
      send(message) {
        if (socket && socket.readyState === WebSocket.OPEN) {
          socket.send(JSON.stringify(message));
          return true;
        }
        return false;
      },
      get open() {
        return Boolean(socket && socket.readyState === WebSocket.OPEN);
      },
      /** Give up the current socket (no replies came) and connect again at once. */
      restart() {
        const old = socket;
        if (!old || stopped) return;
        socket = null;
        try {
          old.close(4000, "no reply");
        } catch (error) {
          // closing a broken socket may throw; it is dropped either way
        }
        if (handlers.close) handlers.close({ code: 4000 }, false);
        if (retryTimer !== null) clearTimeout(retryTimer);
        retryTimer = setTimeout(open, 200);
      },
    };
  }

  function setConnection(element, online, text) {
    if (!element) return;
    element.textContent = text;
    element.classList.toggle("is-online", online);
    element.classList.toggle("is-offline", !online);
  }

  window.AtpomdpRobot = { Speaker, connect, bindVoiceToggle, setConnection };

  /* --- the full-screen robot page ---------------------------------------------------- */
  const body = document.body;
  if (!body.classList.contains("robot-page") || !body.dataset.robotKey) return;
  const connection = document.getElementById("connection");
  const speaker = new Speaker(document.querySelector(".robot"), document.getElementById("caption"), {
    msPerChar: body.dataset.captionMsPerChar,
    minMs: body.dataset.captionMinMs,
  });
  bindVoiceToggle(document.getElementById("voice-toggle"), speaker);
  connect("/robot/" + encodeURIComponent(body.dataset.robotKey), {
    open() {
      setConnection(connection, true, "Connected");
    },
    message(message) {
      if (message.type === "say") speaker.say(message.utterances);
      else if (message.type === "error" && message.code === "unknown_session") {
        setConnection(connection, false, "This robot link is not valid.");
      }
    },
    close(event, final) {
      speaker.interrupt();
      if (!final) setConnection(connection, false, "Reconnecting…");
    },
  });
})();
