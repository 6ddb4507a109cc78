// NOIR socket worker. It owns the page's WebSocket so that every server frame is stamped with its
// arrival time even while the page's main thread is busy (drawing, layout, a GPU readback): a pong
// that waits behind a frame must not look like a slow network. It knows nothing of the protocol;
// it forwards text frames both ways. Started from a Blob by ws.rs.
//
// main -> worker: {op: "open", id, url, timeOriginMs} | {op: "send", id, text} | {op: "close", id}
// worker -> main: {id, ev: "open" | "error" | "binary"} | {id, ev: "message", text, tUs}
//                 | {id, ev: "close", code, reason}
// tUs is in µs on the page's clock (its performance.now()), not the worker's.

let socket = null;
let socketId = 0;
let pageTimeOriginMs = performance.timeOrigin;

const nowPageUs = () => (performance.timeOrigin + performance.now() - pageTimeOriginMs) * 1000;

function detach() {
  if (socket !== null) {
    socket.onopen = socket.onmessage = socket.onerror = socket.onclose = null;
    socket.close();
    socket = null;
  }
}

onmessage = (event) => {
  const m = event.data;
  if (m.op === "open") {
    detach();
    pageTimeOriginMs = m.timeOriginMs;
    const id = m.id;
    socketId = id;
    let ws;
    try {
      ws = new WebSocket(m.url);
    } catch (err) {
      postMessage({ id, ev: "close", code: 0, reason: String(err) });
      return;
    }
    ws.onopen = () => postMessage({ id, ev: "open" });
    ws.onmessage = (e) => {
      const tUs = nowPageUs();
      if (typeof e.data === "string") {
        postMessage({ id, ev: "message", text: e.data, tUs });
      } else {
        postMessage({ id, ev: "binary" });
      }
    };
    ws.onerror = () => postMessage({ id, ev: "error" });
    ws.onclose = (e) => {
      if (socket === ws) socket = null;
      postMessage({ id, ev: "close", code: e.code, reason: e.reason });
    };
    socket = ws;
  } else if (m.op === "send") {
    if (socket !== null && m.id === socketId && socket.readyState === WebSocket.OPEN) {
      socket.send(m.text);
    }
  } else if (m.op === "close") {
    if (socket !== null && m.id === socketId) socket.close();
  }
};
