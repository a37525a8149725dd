// craniosim planner page: the face's fast path (see craniosim.webplanner).
//
// A slider change is answered by the server with ONE message on the topic "craniosim.skin":
// the moving skin's float32 points, normals and displacement values, the bone segments'
// 4 x 4 matrices (column-major, as trame-vtk sends them to vtk.js), the frame number and the server's
// timing. This component, placed inside trame-vtk's local view (it injects the view that
// trame-vtk provides to its children), writes them into the vtk.js objects the view
// synchronised from the server's scene (looked up by their scene ids) and renders at
// once: no scene description, no array fetched by hash, no second round trip.
//
// The vtk.js arrays are replaced, never written in place: the view's array cache keeps
// the arrays it fetched by hash, and a later scene update (a display switch) that names
// one of them sets it again. A scene update still being synchronised when a newer face
// arrives is followed by this face again (afterScene), so the page never falls back to an
// older face.
(function () {
  const { inject, onMounted, onBeforeUnmount } = window.Vue;

  // Multisampling (antialiasing) costs a software WebGL (SwiftShader, llvmpipe) about four
  // times the drawing time of the face, a GPU nothing: where WebGL runs in software, the
  // view's context is made without it (the page's address can ask otherwise: ?antialias=1
  // or ?antialias=0). This runs before the view makes its context (scripts load before
  // the page's components).
  function softwareWebGL() {
    try {
      const canvas = document.createElement("canvas");
      const gl = canvas.getContext("webgl2") || canvas.getContext("webgl");
      if (!gl) return false;
      const info = gl.getExtension("WEBGL_debug_renderer_info");
      const name = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
      const lose = gl.getExtension("WEBGL_lose_context");
      if (lose) lose.loseContext();
      return /swiftshader|llvmpipe|softpipe|software/i.test(name);
    } catch (e) {
      return false;
    }
  }
  const asked = new URLSearchParams(window.location.search).get("antialias");
  const antialias = asked === null ? !softwareWebGL() : asked !== "0";
  if (!antialias) {
    const getContext = HTMLCanvasElement.prototype.getContext;
    HTMLCanvasElement.prototype.getContext = function (type, options) {
      if (type === "webgl2" || type === "webgl") options = Object.assign({}, options || {}, { antialias: false });
      return getContext.call(this, type, options);
    };
  }

  // wslink's page client asks for every websocket message as a Blob and reads each one back
  // with Blob.arrayBuffer(): an asynchronous read through the browser's blob storage (another
  // process), for every message, the face's included, one after the other. The page's
  // socket is switched to ArrayBuffers instead, and wslink is handed an object that reads
  // like a Blob (the two calls it makes: slice and arrayBuffer), so a message is decoded in
  // the task it arrives in. trame opens its socket before this script loads: the socket is
  // taken over at the page's next message to the server (wslink keeps no other handle on it
  // that a page script can reach); the messages before that come as Blobs, as before.
  class Bytes {
    constructor(buffer, begin, end) {
      this.buffer = buffer;
      this.begin = begin === undefined ? 0 : begin;
      this.end = end === undefined ? buffer.byteLength : end;
    }
    get size() {
      return this.end - this.begin;
    }
    slice(begin, end) {
      const at = (x, dflt) => (x === undefined ? dflt : x < 0 ? Math.max(this.size + x, 0) : Math.min(x, this.size));
      const b = at(begin, 0);
      return new Bytes(this.buffer, this.begin + b, this.begin + Math.max(at(end, this.size), b));
    }
    arrayBuffer() {
      return Promise.resolve(this.buffer.slice(this.begin, this.end));
    }
  }
  const sockets = new WeakSet();
  let socket = null; // the socket taken over (tests read its binaryType and extensions)
  function takeArrayBuffers(ws) {
    sockets.add(ws);
    socket = ws;
    const handler = ws.onmessage;
    if (typeof handler !== "function") return;
    ws.binaryType = "arraybuffer";
    ws.onmessage = (e) => handler.call(ws, e.data instanceof ArrayBuffer ? { data: new Bytes(e.data) } : e);
  }
  const send = WebSocket.prototype.send;
  WebSocket.prototype.send = function (data) {
    if (!sockets.has(this)) takeArrayBuffers(this);
    return send.call(this, data);
  };

  function floats(bytes) {
    // msgpack hands binary fields over as Uint8Array views, at any offset: copy to align
    if (bytes instanceof ArrayBuffer) return new Float32Array(bytes.slice(0));
    return new Float32Array(bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength));
  }

  const state = { view: null, last: null, lastDelta: -1, applied: -1 };
  const pixel = new Uint8Array(4);

  function finish(view) {
    // WebGL draws asynchronously: reading one pixel back returns once the drawing is done
    const canvas = view.openglRenderWindow.getCanvas();
    const gl = canvas && (canvas.getContext("webgl2") || canvas.getContext("webgl"));
    if (gl) gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, pixel);
  }

  function apply(msg, arrived, notify) {
    const view = state.view;
    if (!view || !view.ctx) return false;
    const ctx = view.ctx;
    for (const part of msg.parts) {
      const pd = ctx.getInstance(part.id);
      if (!pd) return false; // the scene is not in the page yet: its first load brings the face
      pd.getPoints().setData(floats(part.points), 3);
      pd.getPoints().modified();
      const pdata = pd.getPointData();
      const normals = pdata.getNormals();
      if (normals) normals.setData(floats(part.normals), 3);
      const values = pdata.getArrayByName(part.name);
      if (values) values.setData(floats(part.values), 1);
      pdata.modified();
      pd.modified();
    }
    for (const [id, m] of Object.entries(msg.actors || {})) {
      const actor = ctx.getInstance(id);
      if (actor) actor.setUserMatrix(Float64Array.from(m));
    }
    const set = performance.now();
    if (view.renderer) view.renderer.resetCameraClippingRange();
    view.renderWindow.render(); // now, not in a later task: the picture goes out with the next frame
    const rendered = performance.now();
    if (notify && window.__csFinish) finish(view); // measuring: wait until the pixels are in the canvas
    state.applied = msg.frame;
    if (notify && window.__csLoaded) {
      window.__csLoaded({ frame: msg.frame, arrived: arrived, applied: performance.now(), timing: msg.timing,
                          steps: { set: set, rendered: rendered } });
    }
    return true;
  }

  const CraniosimSkin = {
    props: { topic: { type: String, default: "craniosim.skin" } },
    setup(props) {
      const view = inject("view", null);
      const trame = inject("trame");
      const subs = [];
      onMounted(() => {
        state.view = view;
        const session = trame.client.getConnection().getSession();
        subs.push(session.subscribe(props.topic, ([msg]) => {
          const arrived = performance.now();
          state.last = msg;
          apply(msg, arrived, true);
        }));
        subs.push(session.subscribe("trame.vtk.delta", ([d]) => {
          if (d && d.extra && d.extra.craniosimFrame !== undefined) state.lastDelta = d.extra.craniosimFrame;
        }));
        // the server sends faces this way only to a page that says it can draw them
        trame.state.set("skin_fast", !!(view && view.ctx && view.renderWindow));
      });
      onBeforeUnmount(() => {
        const session = trame.client.getConnection().getSession();
        while (subs.length) session.unsubscribe(subs.pop());
        state.view = null;
      });
      return {};
    },
    template: '<div style="display: none;"></div>',
  };

  window.craniosim_planner = {
    install(app) {
      app.component("craniosim-skin", CraniosimSkin);
    },
    // after the view has loaded a scene update: show the newest face again if it is newer
    afterScene() {
      if (state.last && state.last.frame > state.lastDelta) apply(state.last, performance.now(), false);
    },
    // what the page draws: the points of the moving skin, as vtk.js holds them (tests compare them)
    points() {
      if (!state.view || !state.last) return null;
      const pd = state.view.ctx.getInstance(state.last.parts[0].id);
      return pd ? Array.from(pd.getPoints().getData()) : null;
    },
    frame() {
      return state.applied;
    },
    // the page's websocket as taken over: how it receives messages, its extensions (compression)
    socket() {
      return socket && { binaryType: socket.binaryType, extensions: socket.extensions };
    },
    antialias: antialias,
  };
})();
