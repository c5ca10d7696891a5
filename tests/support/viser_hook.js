// Remembers the Web Worker that viser's client talks to (its websocket lives in that worker):
// the client hands it outgoing messages as worker.postMessage({type: "send", message}), so a
// test can send what the client would through window.__viserWorker.
(() => {
  const post = Worker.prototype.postMessage;
  Worker.prototype.postMessage = function (...args) {
    window.__viserWorker = this;
    return post.apply(this, args);
  };
})();
