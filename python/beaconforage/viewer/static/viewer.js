// The beaconforage viewer page: draws the frames the server streams over /ws on a canvas,
// and sends the controls back. Plain JavaScript, no build step. The drawing follows
// beaconforage/render.py (the same colours, sizes and layers, from hello.style).
"use strict";

(function () {
  const viewer = {
    hello: null, // fixed for a run: layout, style, seed, probabilities, ...
    frame: null, // the world now (Frame.to_message)
    state: { playing: false, speed: 100, finished: false },
    series: [], // [step, pellets] seen so far (live) or the whole recording (replay)
    selected: null, // {kind: "robot" | "beacon", id} kept by a click
    hovered: null,
    layers: { edges: true, foraging: false, ferrying: false, wandering: false },
    frames: 0, // frames received since the page opened
  };
  window.viewer = viewer; // for tests and for the curious, in the browser's console

  const $ = (id) => document.getElementById(id);
  const field = $("field");
  const chart = $("chart");
  const tooltip = $("tooltip");
  let socket = null;
  let dirty = true;
  let geometry = null; // canvas pixels <-> field units

  // --- connection ----------------------------------------------------------------------

  function connect() {
    const scheme = location.protocol === "https:" ? "wss://" : "ws://";
    // The token the viewer printed in its address, when it listens beyond this machine.
    socket = new WebSocket(scheme + location.host + "/ws" + location.search);
    socket.addEventListener("message", (event) => receive(JSON.parse(event.data)));
    socket.addEventListener("open", () => { $("connection").textContent = ""; });
    socket.addEventListener("close", () => {
      $("connection").textContent = "disconnected: is the server still running? Reload to reconnect.";
      updateControls();
    });
  }

  function send(message) {
    if (socket && socket.readyState === WebSocket.OPEN) socket.send(JSON.stringify(message));
  }

  function receive(message) {
    switch (message.type) {
      case "hello": onHello(message); break;
      case "frame": onFrame(message); break;
      case "state": viewer.state = message; updateControls(); break;
      case "error": showError(message.message); break;
    }
  }

  function onHello(hello) {
    viewer.hello = hello;
    viewer.frame = null;
    viewer.series = hello.mode === "replay"
      ? hello.series.steps.map((step, index) => [step, hello.series.pellets[index]])
      : [];
    viewer.selected = null;
    showError(null);
    const what = hello.mode === "replay" ? "recording " + hello.source : hello.source;
    $("run-name").textContent = `${hello.name} · ${hello.robots} robots · seed ${hello.seed} · ${what}`;
    buildProbabilities(hello);
    buildLegend(hello.style);
    for (const swatch of document.querySelectorAll(".swatch")) {
      swatch.style.background = hello.style.heat[swatch.dataset.heat];
    }
    const replay = hello.mode === "replay";
    $("timeline-row").hidden = !replay;
    $("new-seed").hidden = replay;
    if (replay) {
      $("timeline").min = hello.series.steps[0];
      $("timeline").max = hello.total_steps;
    }
    resize();
    updateControls();
  }

  function onFrame(frame) {
    viewer.frame = frame;
    viewer.frames += 1;
    if (viewer.hello && viewer.hello.mode === "live") {
      const last = viewer.series[viewer.series.length - 1];
      if (!last || last[0] !== frame.step) viewer.series.push([frame.step, frame.pellets]);
    }
    dirty = true;
  }

  // --- controls --------------------------------------------------------------------------

  function updateControls() {
    const hello = viewer.hello;
    const state = viewer.state;
    const open = socket && socket.readyState === WebSocket.OPEN;
    $("play").textContent = state.playing ? "Pause" : "Play";
    $("play").disabled = !open || (state.finished && !state.playing);
    $("step").disabled = !open || state.finished;
    $("restart").disabled = !open;
    $("new-seed").disabled = !open;
    $("apply").disabled = !open || !hello || hello.mode !== "live";
    if (hello) {
      const index = hello.speeds.indexOf(state.speed);
      $("speed").max = hello.speeds.length - 1;
      if (index >= 0) $("speed").value = index;
      $("speed-label").textContent = `${state.speed} steps/s`;
    }
    updateStatus();
  }

  function updateStatus() {
    const { hello, frame, state } = viewer;
    if (!hello || !frame) return;
    const robots = frame.robots;
    let foraging = 0, ferrying = 0, waiting = 0;
    for (let i = 0; i < robots.x.length; i++) {
      if (!robots.released[i]) waiting++;
      else if (robots.ferrying[i]) ferrying++;
      else foraging++;
    }
    let deployed = 0, inactive = 0;
    const beacons = frame.beacons;
    for (let i = 0; i < beacons.x.length; i++) {
      if (beacons.kind[i] !== 2 || beacons.place[i] !== 0) continue;
      if (beacons.deployed[i]) deployed++; else inactive++;
    }
    const parts = [
      `<b>step ${frame.step}</b> of ${hello.total_steps} (${clock(frame.step, hello.steps_per_hour)})`,
      `<b>${frame.pellets}</b> pellets delivered`,
      `beacons: ${deployed} deployed, ${inactive} inactive in the field`,
      `robots: ${foraging} foraging, ${ferrying} ferrying` + (waiting ? `, ${waiting} waiting in the nest` : ""),
    ];
    parts.push(state.finished ? "finished" : state.playing ? "playing" : "paused");
    $("status").innerHTML = parts.join("<br>");
    if (hello.mode === "replay") $("timeline").value = frame.step;
    updateActivity();
  }

  // What the robots did so far: the controllers' counters and the robots' time use, by
  // the names in layout.activity (docs/results-format.md; none in an old recording).
  const ACTIVITY = [
    ["deploys", (a) => `${a.deploys} placed of ${a.deploy_tries} tried`],
    ["deploys failed", (a) =>
      `spot check ${a.deploy_failed_spot_check}, wall ${a.deploy_failed_wall}, robot on spot ` +
      `${a.deploy_failed_robot_on_spot}, gave up ${a.deploy_failed_gave_up}, too long ${a.deploy_failed_too_long}`],
    ["beacons", (a, frame) =>
      `${sum(frame.robots.beacons_carried)} held now; ${a.acquired_from_dispenser} taken from the dispenser, ` +
      `${a.acquired_in_field} in the field, ${a.beacons_returned} given back`],
    ["MoveBeacon", (a) => `${a.moves} moves; ${conditions(a, "can_move")}`],
    ["RemoveBeacon", (a) => `${a.removes} removals; ${conditions(a, "can_remove")}`],
    ["GoTo", (a) =>
      `${a.goto_arrived} arrived, ${a.goto_lost_sight} lost sight, ${a.goto_gave_up} gave up, ` +
      `${a.goto_target_gone} target gone`],
    ["Panic", (a) => `${a.panics_found_network} found the network, ${a.panics_gave_up} gave up`],
    ["time", (a) => {
      const all = a.time_in_nest + a.time_surveying + a.time_travelling + a.time_waiting_for_sight +
        a.time_walking + a.time_spiralling;
      const share = (x) => (all ? `${((100 * x) / all).toFixed(1)}%` : "-");
      return `surveying ${share(a.time_surveying)}, travelling ${share(a.time_travelling)}, waiting ` +
        `${share(a.time_waiting_for_sight)}, walking ${share(a.time_walking)}, spiralling ` +
        `${share(a.time_spiralling)}; bumping ${share(a.time_bumping)}`;
    }],
  ];

  function sum(values) {
    let total = 0;
    for (const value of values) total += value;
    return total;
  }

  // "held 12 of 340 checks, most often failing (1)": a CanMove/CanRemove tally.
  function conditions(a, check) {
    let checks = a[check + "_ok"], worst = -1;
    for (let k = 0; k <= 5; k++) {
      const failed = a[`${check}_unmet_${k}`];
      checks += failed;
      if (failed > 0 && (worst < 0 || failed > a[`${check}_unmet_${worst}`])) worst = k;
    }
    const most = worst < 0 ? "" : `, most often failing (${worst})`;
    return `held ${a[check + "_ok"]} of ${checks} checks${most}`;
  }

  function updateActivity() {
    const { hello, frame } = viewer;
    const table = $("activity");
    const names = hello.layout.activity || [];
    if (!names.length || !frame.activity || frame.activity.length !== names.length) {
      table.innerHTML = "<tr><td>This recording has no counters (made before they existed).</td></tr>";
      return;
    }
    const counts = {};
    names.forEach((name, index) => (counts[name] = frame.activity[index]));
    table.innerHTML = ACTIVITY.map(([label, text]) => `<tr><th>${label}</th><td>${text(counts, frame)}</td></tr>`).join("");
  }

  function clock(step, perHour) {
    const minutes = Math.floor((step * 60) / perHour);
    return `${Math.floor(minutes / 60)} h ${String(minutes % 60).padStart(2, "0")} min`;
  }

  function buildProbabilities(hello) {
    const box = $("probability-fields");
    box.textContent = "";
    const live = hello.mode === "live";
    for (const [name, value] of Object.entries(hello.probabilities)) {
      const label = document.createElement("label");
      label.htmlFor = "p-" + name;
      label.textContent = name;
      const input = document.createElement("input");
      input.id = "p-" + name;
      input.name = name;
      input.type = "text";
      input.inputMode = "decimal";
      input.value = String(value);
      input.dataset.current = String(value);
      input.disabled = !live;
      input.addEventListener("input", () => input.classList.toggle("changed", input.value !== input.dataset.current));
      box.append(label, input);
    }
    // Live, the button says it restarts and its tooltip says how; a replay says why it is off.
    $("apply").title = live ? hello.note : "";
    $("restart-note").textContent = live ? "" : "A recorded run: these are the values it was recorded with.";
    $("restart-note").hidden = live;
  }

  function changedProbabilities() {
    const values = {};
    for (const input of $("probability-fields").querySelectorAll("input")) {
      if (input.value.trim() !== input.dataset.current) values[input.name] = input.value.trim();
    }
    return values;
  }

  function showError(text) {
    $("error").hidden = !text;
    $("error").textContent = text || "";
  }

  $("play").addEventListener("click", () => send({ type: viewer.state.playing ? "pause" : "play" }));
  $("step").addEventListener("click", () => send({ type: "step" }));
  $("restart").addEventListener("click", () => {
    const hello = viewer.hello;
    send(hello && hello.mode === "live"
      ? { type: "restart", seed: hello.seed, probabilities: changedProbabilities() }
      : { type: "restart" });
  });
  $("new-seed").addEventListener("click", () => send({ type: "restart", seed: null, probabilities: changedProbabilities() }));
  $("save-frame").addEventListener("click", () => {
    const { hello, frame } = viewer;
    if (!hello || !frame) return;
    field.toBlob((blob) => {
      const link = document.createElement("a");
      link.href = URL.createObjectURL(blob);
      link.download = `${hello.name}-seed${hello.seed}-step${frame.step}.png`;
      link.click();
      URL.revokeObjectURL(link.href);
    }, "image/png");
  });
  $("speed").addEventListener("input", () => {
    if (!viewer.hello) return;
    const speed = viewer.hello.speeds[Number($("speed").value)];
    $("speed-label").textContent = `${speed} steps/s`;
    send({ type: "speed", value: speed });
  });
  $("timeline").addEventListener("input", () => send({ type: "seek", step: Number($("timeline").value) }));
  $("probabilities").addEventListener("submit", (event) => {
    event.preventDefault();
    if (!viewer.hello) return;
    send({ type: "restart", seed: viewer.hello.seed, probabilities: changedProbabilities() });
  });
  for (const name of Object.keys(viewer.layers)) {
    $("layer-" + name).addEventListener("change", (event) => {
      viewer.layers[name] = event.target.checked;
      dirty = true;
    });
    viewer.layers[name] = $("layer-" + name).checked;
  }
  document.addEventListener("keydown", (event) => {
    if (event.target instanceof HTMLInputElement && event.target.type === "text") return;
    if (event.key === " ") { event.preventDefault(); $("play").click(); }
    else if (event.key === "ArrowRight") { event.preventDefault(); $("step").click(); }
    else if (event.key === "Escape") { viewer.selected = null; dirty = true; }
  });

  // --- drawing the field ---------------------------------------------------------------

  function resize() {
    const ratio = window.devicePixelRatio || 1;
    const box = field.getBoundingClientRect();
    field.width = Math.max(1, Math.round(box.width * ratio));
    field.height = Math.max(1, Math.round(box.height * ratio));
    const chartBox = chart.getBoundingClientRect();
    chart.width = Math.max(1, Math.round(chartBox.width * ratio));
    chart.height = Math.max(1, Math.round(110 * ratio));
    dirty = true;
  }

  function computeGeometry() {
    const layout = viewer.hello.layout;
    const ratio = window.devicePixelRatio || 1;
    const pad = 10 * ratio;
    const scale = Math.min((field.width - 2 * pad) / layout.width, (field.height - 2 * pad) / layout.height);
    const left = (field.width - layout.width * scale) / 2;
    const top = (field.height - layout.height * scale) / 2;
    return {
      ratio, scale, left, top,
      x: (x) => left + x * scale,
      y: (y) => top + (layout.height - y) * scale, // y grows upwards, as in render.py
      fieldX: (px) => (px - left) / scale,
      fieldY: (py) => layout.height - (py - top) / scale,
    };
  }

  function beaconRadius(layout) {
    return Math.max(0.8 * layout.robot_radius, 0.006 * Math.max(layout.width, layout.height));
  }

  function inField(beacons, i) { return beacons.place[i] === 0; }

  function networkEdges(layout, beacons) {
    const ids = [];
    for (let i = 0; i < beacons.x.length; i++) if (inField(beacons, i) && beacons.deployed[i]) ids.push(i);
    const range2 = layout.beacon_range * layout.beacon_range;
    const edges = [];
    for (let a = 0; a < ids.length; a++) {
      for (let b = a + 1; b < ids.length; b++) {
        const dx = beacons.x[ids[a]] - beacons.x[ids[b]];
        const dy = beacons.y[ids[a]] - beacons.y[ids[b]];
        if (dx * dx + dy * dy <= range2) edges.push([ids[a], ids[b]]);
      }
    }
    return edges;
  }
  viewer.networkEdges = networkEdges; // for tests: render.network_edges' twin

  // The heat of render.heat_grid: each deployed beacon's value relative to the frame's
  // largest, spread as a Gaussian; the strongest beacon at a point wins. With several
  // layers on, each point shows the layer that is strongest there (render.heat_image), so
  // colours never mix into a muddy blend.
  const heatCanvas = document.createElement("canvas");
  function heatGrid(layout, style, beacons, pheromone, columns, rows) {
    const grid = new Float32Array(rows * columns);
    const shown = [];
    let largest = 0;
    for (let i = 0; i < beacons.x.length; i++) {
      if (!inField(beacons, i) || !beacons.deployed[i]) continue;
      const value = Math.abs(beacons[pheromone][i]);
      shown.push([beacons.x[i], beacons.y[i], value]);
      largest = Math.max(largest, value);
    }
    if (largest <= 0) return grid;
    const sigma = style.heat_sigma * layout.beacon_range;
    const alongX = new Float32Array(columns);
    const alongY = new Float32Array(rows);
    for (const [bx, by, value] of shown) {
      const weight = value / largest;
      if (weight <= 0) continue;
      for (let c = 0; c < columns; c++) {
        const d = ((c + 0.5) * layout.width) / columns - bx;
        alongX[c] = Math.exp(-(d * d) / (2 * sigma * sigma));
      }
      for (let r = 0; r < rows; r++) {
        const d = ((r + 0.5) * layout.height) / rows - by;
        alongY[r] = weight * Math.exp(-(d * d) / (2 * sigma * sigma));
      }
      for (let r = 0; r < rows; r++) {
        if (alongY[r] < 1e-3) continue;
        const row = (rows - 1 - r) * columns; // image row 0 is the top of the field
        for (let c = 0; c < columns; c++) {
          const v = alongY[r] * alongX[c];
          if (v > grid[row + c]) grid[row + c] = v;
        }
      }
    }
    return grid;
  }

  // The heat layers' grids that drawHeat paints, 128 cells along the field's longer side
  // (render.heat_grid's `cells`); each grid's row 0 is the top of the field.
  function heatGrids(layout, style, beacons, pheromones) {
    const cells = 128;
    const columns = Math.max(1, Math.round((cells * layout.width) / Math.max(layout.width, layout.height)));
    const rows = Math.max(1, Math.round((cells * layout.height) / Math.max(layout.width, layout.height)));
    const grids = pheromones.map((name) => heatGrid(layout, style, beacons, name, columns, rows));
    return { columns, rows, grids };
  }

  function drawHeat(ctx, g, layout, style, beacons, pheromones) {
    if (!pheromones.length) return;
    const { columns, rows, grids } = heatGrids(layout, style, beacons, pheromones);
    const colours = pheromones.map((name) => rgb(style.heat[name]));
    heatCanvas.width = columns;
    heatCanvas.height = rows;
    const hctx = heatCanvas.getContext("2d");
    const image = hctx.createImageData(columns, rows);
    for (let k = 0; k < rows * columns; k++) {
      let strongest = 0;
      for (let layer = 1; layer < grids.length; layer++) if (grids[layer][k] > grids[strongest][k]) strongest = layer;
      const [red, green, blue] = colours[strongest];
      image.data[4 * k] = red;
      image.data[4 * k + 1] = green;
      image.data[4 * k + 2] = blue;
      image.data[4 * k + 3] = Math.round(255 * grids[strongest][k] * style.heat_alpha);
    }
    hctx.putImageData(image, 0, 0);
    ctx.imageSmoothingEnabled = true;
    ctx.drawImage(heatCanvas, g.x(0), g.y(layout.height), layout.width * g.scale, layout.height * g.scale);
  }

  viewer.heatGrids = heatGrids; // for tests: render.heat_grid's twin

  function rgb(hex) {
    const n = parseInt(hex.slice(1), 16);
    return [(n >> 16) & 255, (n >> 8) & 255, n & 255];
  }

  function circle(ctx, x, y, radius) {
    ctx.beginPath();
    ctx.arc(x, y, radius, 0, 2 * Math.PI);
  }

  // The nests, then the food sources: beacons 0, 1, ... drawn where the frame has them (a
  // food source may move), with the layout's radii.
  function landmarks(layout, beacons) {
    const named = [...layout.nests.map(() => "nest"), ...layout.foods.map(() => "food")];
    const radii = [...layout.nests, ...layout.foods].map((disk) => disk[2]);
    return named.map((name, i) => ({ name, id: i, x: beacons.x[i], y: beacons.y[i], r: radii[i] }));
  }

  function drawWalls(ctx, g, layout, style) {
    ctx.fillStyle = style.wall;
    for (const polygon of layout.solid_walls) {
      ctx.beginPath();
      polygon.forEach(([x, y], k) => (k === 0 ? ctx.moveTo(g.x(x), g.y(y)) : ctx.lineTo(g.x(x), g.y(y))));
      ctx.closePath();
      ctx.fill();
    }
    ctx.strokeStyle = style.wall;
    ctx.lineWidth = 3 * g.ratio;
    ctx.lineCap = "round";
    ctx.beginPath();
    for (const [x1, y1, x2, y2] of layout.walls) {
      ctx.moveTo(g.x(x1), g.y(y1));
      ctx.lineTo(g.x(x2), g.y(y2));
    }
    ctx.stroke();
    ctx.lineCap = "butt";
  }

  function drawField() {
    const ctx = field.getContext("2d");
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, field.width, field.height);
    const { hello, frame } = viewer;
    if (!hello || !frame) return;
    const layout = hello.layout;
    const style = hello.style;
    const g = (geometry = computeGeometry());
    const px = g.ratio;

    ctx.fillStyle = style.background;
    ctx.fillRect(g.x(0), g.y(layout.height), layout.width * g.scale, layout.height * g.scale);

    const beacons = frame.beacons;
    drawHeat(ctx, g, layout, style, beacons, hello.pheromones.filter((name) => viewer.layers[name]));
    drawWalls(ctx, g, layout, style);

    if (viewer.layers.edges) {
      ctx.strokeStyle = style.edge;
      ctx.globalAlpha = style.edge_alpha;
      ctx.lineWidth = 1 * px;
      ctx.beginPath();
      for (const [a, b] of networkEdges(layout, beacons)) {
        ctx.moveTo(g.x(beacons.x[a]), g.y(beacons.y[a]));
        ctx.lineTo(g.x(beacons.x[b]), g.y(beacons.y[b]));
      }
      ctx.stroke();
      ctx.globalAlpha = 1;
    }

    const radius = beaconRadius(layout) * g.scale;
    for (let i = 0; i < beacons.x.length; i++) {
      if (!inField(beacons, i) || beacons.kind[i] !== 2) continue;
      const x = g.x(beacons.x[i]), y = g.y(beacons.y[i]);
      circle(ctx, x, y, radius);
      if (beacons.deployed[i]) {
        ctx.fillStyle = beacons.disused[i] ? style.beacon_disused : style.beacon_deployed;
        ctx.fill();
      } else {
        ctx.fillStyle = "#ffffff";
        ctx.fill();
        ctx.strokeStyle = style.beacon_inactive;
        ctx.lineWidth = 1.5 * px;
        ctx.stroke();
      }
      if (beacons.lock[i] >= 0) {
        circle(ctx, x, y, radius * 1.6);
        ctx.strokeStyle = style.beacon_locked;
        ctx.lineWidth = 1.3 * px;
        ctx.stroke();
      }
    }

    const places = landmarks(layout, beacons);
    for (const { name, x, y, r } of places) {
      ctx.globalAlpha = 0.85;
      circle(ctx, g.x(x), g.y(y), r * g.scale);
      ctx.fillStyle = style[name];
      ctx.fill();
      ctx.globalAlpha = 1;
    }

    drawRobots(ctx, g, layout, style, frame.robots);

    // The landmarks' names over the robots that crowd them, on a white halo.
    for (const { name, x, y, r } of places) {
      ctx.font = `600 ${12 * px}px system-ui, sans-serif`;
      ctx.textAlign = "center";
      ctx.textBaseline = "bottom";
      ctx.lineJoin = "round";
      ctx.lineWidth = 3 * px;
      ctx.strokeStyle = "rgba(255, 255, 255, 0.9)";
      ctx.strokeText(name, g.x(x), g.y(y + r) - 3 * px);
      ctx.fillStyle = style[name];
      ctx.fillText(name, g.x(x), g.y(y + r) - 3 * px);
    }
    drawSelection(ctx, g, layout, style);

    // The walls last, over anything that reaches the border.
    ctx.strokeStyle = style.wall;
    ctx.lineWidth = 3 * px;
    ctx.strokeRect(g.x(0), g.y(layout.height), layout.width * g.scale, layout.height * g.scale);
  }

  function drawRobots(ctx, g, layout, style, robots) {
    const r = layout.robot_radius * g.scale;
    const px = g.ratio;
    for (let i = 0; i < robots.x.length; i++) {
      if (!robots.released[i]) continue; // waiting inside the nest, not yet in the field
      const x = g.x(robots.x[i]), y = g.y(robots.y[i]);
      const cos = Math.cos(robots.heading[i]), sin = Math.sin(robots.heading[i]);
      circle(ctx, x, y, r);
      ctx.fillStyle = robots.ferrying[i] ? style.robot_ferrying : style.robot_foraging;
      ctx.fill();
      ctx.strokeStyle = style.robot_edge;
      ctx.lineWidth = 0.7 * px;
      ctx.stroke();
      ctx.beginPath(); // heading: a tick from the centre out past the rim
      ctx.moveTo(x, y);
      ctx.lineTo(x + style.heading_length * r * cos, y - style.heading_length * r * sin);
      ctx.lineWidth = 1.3 * px;
      ctx.stroke();
      if (robots.food[i]) { // a small pellet: the body's colour still reads around it
        circle(ctx, x, y, r * style.pellet_radius);
        ctx.fillStyle = style.food;
        ctx.fill();
      }
      if (robots.beacons_carried[i] > 0) { // a carried beacon rides at the robot's back
        const side = r * 0.8;
        const bx = x - r * cos, by = y + r * sin;
        ctx.fillStyle = style.beacon_deployed;
        ctx.fillRect(bx - side / 2, by - side / 2, side, side);
      }
    }
  }

  function drawSelection(ctx, g, layout, style) {
    const frame = viewer.frame;
    for (const item of [viewer.selected, viewer.hovered]) {
      if (!item) continue;
      const table = item.kind === "robot" ? frame.robots : frame.beacons;
      if (item.id >= table.x.length) continue;
      const x = g.x(table.x[item.id]), y = g.y(table.y[item.id]);
      const size = item.kind === "robot" ? layout.robot_radius : beaconRadius(layout);
      if (item.kind === "robot") { // where it is heading: current beacon and next
        const beacons = frame.beacons;
        for (const [key, dash] of [["c", []], ["n", [4 * g.ratio, 3 * g.ratio]]]) {
          const target = frame.robots[key][item.id];
          if (target < 0 || target >= beacons.x.length) continue;
          ctx.setLineDash(dash);
          ctx.beginPath();
          ctx.moveTo(x, y);
          ctx.lineTo(g.x(beacons.x[target]), g.y(beacons.y[target]));
          ctx.strokeStyle = "#111";
          ctx.lineWidth = 1.2 * g.ratio;
          ctx.stroke();
        }
        ctx.setLineDash([]);
      }
      circle(ctx, x, y, Math.max(size * g.scale * 2.2, 8 * g.ratio));
      ctx.strokeStyle = item === viewer.selected ? "#111" : "#555";
      ctx.lineWidth = (item === viewer.selected ? 2 : 1.2) * g.ratio;
      ctx.stroke();
    }
  }

  // --- the chart of pellets delivered --------------------------------------------------

  function drawChart() {
    const ctx = chart.getContext("2d");
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, chart.width, chart.height);
    const { hello, frame } = viewer;
    if (!hello) return;
    const px = window.devicePixelRatio || 1;
    const series = viewer.series;
    const left = 34 * px, right = chart.width - 8 * px, top = 8 * px, bottom = chart.height - 20 * px;
    const perHour = hello.steps_per_hour;
    const lastStep = hello.mode === "replay" ? hello.total_steps : Math.max(perHour / 4, frame ? frame.step : 0);
    let most = 10;
    for (const [, pellets] of series) most = Math.max(most, pellets);
    const x = (step) => left + ((right - left) * step) / lastStep;
    const y = (pellets) => bottom - ((bottom - top) * pellets) / most;
    ctx.font = `${10 * px}px system-ui, sans-serif`;
    ctx.fillStyle = "#666";
    ctx.strokeStyle = "#ccc";
    ctx.lineWidth = 1 * px;
    ctx.beginPath();
    ctx.moveTo(left, top); ctx.lineTo(left, bottom); ctx.lineTo(right, bottom);
    ctx.stroke();
    ctx.textAlign = "right"; ctx.textBaseline = "middle";
    ctx.fillText(String(most), left - 4 * px, top + 4 * px);
    ctx.fillText("0", left - 4 * px, bottom);
    ctx.textAlign = "center"; ctx.textBaseline = "top";
    const hours = lastStep / perHour;
    const tick = [0.25, 0.5, 1, 2, 3, 4, 6, 12, 24].find((t) => hours / t <= 5) || Math.ceil(hours / 5);
    for (let h = 0; h <= hours + 1e-9; h += tick) {
      const tx = x(h * perHour);
      ctx.textAlign = tx > right - 14 * px ? "right" : "center";
      ctx.fillText(`${h} h`, Math.min(tx, right), bottom + 4 * px);
    }
    // Pellets per 15 minutes, the paper's metric: each finished window as a bar, on a scale
    // of its own (its largest at the right).
    const windows = pelletsPerWindow(series, perHour / 4);
    if (windows.length) {
      const most = Math.max(1, ...windows.map(([, count]) => count));
      ctx.fillStyle = getComputedStyle(document.documentElement).getPropertyValue("--chart-bar").trim() || "#f5cba7";
      for (const [end, count] of windows) {
        const x0 = x(end - perHour / 4), x1 = x(end);
        const height = ((bottom - top) * count) / most;
        ctx.fillRect(x0 + 0.5 * px, bottom - height, Math.max(1, x1 - x0 - 1 * px), height);
      }
      ctx.fillStyle = "#666";
      ctx.textAlign = "right"; ctx.textBaseline = "top";
      ctx.fillText(`${most} per 15 min`, right, top);
    }
    if (series.length) {
      ctx.strokeStyle = hello.style.robot_ferrying;
      ctx.lineWidth = 1.8 * px;
      ctx.beginPath();
      series.forEach(([step, pellets], index) => (index ? ctx.lineTo(x(step), y(pellets)) : ctx.moveTo(x(step), y(pellets))));
      ctx.stroke();
    }
    if (frame) {
      ctx.strokeStyle = "#333";
      ctx.lineWidth = 1 * px;
      ctx.beginPath();
      ctx.moveTo(x(frame.step), top); ctx.lineTo(x(frame.step), bottom);
      ctx.stroke();
    }
  }

  // [window end, pellets delivered in the window] for every window of `length` steps the
  // series has reached, from the last sample at or before each window's end.
  function pelletsPerWindow(series, length) {
    const windows = [];
    if (!series.length || length <= 0) return windows;
    let sample = 0, before = 0;
    const last = series[series.length - 1][0];
    for (let end = length; end <= last; end += length) {
      while (sample + 1 < series.length && series[sample + 1][0] <= end) sample++;
      const atEnd = series[sample][0] <= end ? series[sample][1] : 0;
      windows.push([end, atEnd - before]);
      before = atEnd;
    }
    return windows;
  }
  viewer.pelletsPerWindow = pelletsPerWindow; // for tests

  // --- hover and click: a robot's or a beacon's state ----------------------------------

  function itemAt(event) {
    const { hello, frame } = viewer;
    if (!hello || !frame || !geometry) return null;
    const box = field.getBoundingClientRect();
    const g = geometry;
    const fx = g.fieldX((event.clientX - box.left) * g.ratio);
    const fy = g.fieldY((event.clientY - box.top) * g.ratio);
    const slack = (8 * g.ratio) / g.scale; // a few pixels around small things
    let best = null;
    let bestDistance = Infinity;
    const consider = (kind, id, x, y, size) => {
      const distance = Math.hypot(x - fx, y - fy);
      if (distance <= Math.max(size, slack) && distance < bestDistance) {
        best = { kind, id };
        bestDistance = distance;
      }
    };
    const robots = frame.robots;
    for (let i = 0; i < robots.x.length; i++) {
      if (robots.released[i]) consider("robot", i, robots.x[i], robots.y[i], hello.layout.robot_radius);
    }
    const beacons = frame.beacons;
    for (let i = 0; i < beacons.x.length; i++) {
      if (!inField(beacons, i)) continue;
      const size = beacons.kind[i] === 2 ? beaconRadius(hello.layout) : landmarks(hello.layout, beacons)[i].r;
      consider("beacon", i, beacons.x[i], beacons.y[i], size);
    }
    return best;
  }

  function describe(item) {
    const { hello, frame } = viewer;
    const named = landmarks(hello.layout, frame.beacons);
    const beaconName = (id) => (id < 0 ? "none" : id < named.length ? `${id} (${named[id].name})` : String(id));
    if (item.kind === "robot") {
      const r = frame.robots;
      const i = item.id;
      if (i >= r.x.length) return "";
      const mode = !r.released[i] ? "waiting in the nest" : r.ferrying[i] ? "FERRYING" : "FORAGING";
      return [
        `<b>Robot ${i}</b>: ${mode}`,
        `program: ${hello.layout.programs[r.program[i]] || r.program[i]}`,
        `carries: ${r.food[i] ? "a food pellet" : "no food"}, ${r.beacons_carried[i]} beacon${r.beacons_carried[i] === 1 ? "" : "s"}`,
        `beacon at hand (c): ${beaconName(r.c[i])}`,
        `came from (p): ${beaconName(r.p[i])}, going to (n): ${beaconName(r.n[i])}`,
        `at (${r.x[i].toFixed(2)}, ${r.y[i].toFixed(2)}), heading ${((r.heading[i] * 180) / Math.PI).toFixed(0)}°`,
      ].join("<br>");
    }
    const b = frame.beacons;
    const i = item.id;
    if (i >= b.x.length) return "";
    const kind = ["nest", "food", "beacon"][b.kind[i]];
    let status = b.deployed[i] ? "deployed" : "inactive";
    if (b.deployed[i] && b.disused[i]) status += ", disused (not updated lately)";
    if (b.place[i] !== 0) status = `${hello.layout.places[b.place[i]]}`;
    return [
      `<b>${kind === "beacon" ? "Beacon" : "Beacon " + kind} ${i}</b>: ${status}`,
      `lock: ${b.lock[i] >= 0 ? "held by robot " + b.lock[i] : "free"}`,
      `foraging ${fmt(b.foraging[i])}, ferrying ${fmt(b.ferrying[i])}`,
      `wandering ${fmt(b.wandering[i])}`,
      `at (${b.x[i].toFixed(2)}, ${b.y[i].toFixed(2)})`,
    ].join("<br>");
  }

  function fmt(value) {
    return Math.abs(value) >= 1e-3 || value === 0 ? value.toFixed(4) : value.toExponential(2);
  }

  field.addEventListener("mousemove", (event) => {
    viewer.hovered = itemAt(event);
    if (viewer.hovered) {
      tooltip.innerHTML = describe(viewer.hovered);
      tooltip.hidden = false;
      // Beside the pointer, flipped to the other side near the canvas' right or bottom edge.
      const box = field.getBoundingClientRect();
      const x = event.clientX - box.left, y = event.clientY - box.top;
      const left = x + 14 + tooltip.offsetWidth > box.width ? x - 14 - tooltip.offsetWidth : x + 14;
      const top = y + 14 + tooltip.offsetHeight > box.height ? y - 14 - tooltip.offsetHeight : y + 14;
      tooltip.style.left = Math.max(0, left) + "px";
      tooltip.style.top = Math.max(0, top) + "px";
    } else {
      tooltip.hidden = true;
    }
    dirty = true;
  });
  field.addEventListener("mouseleave", () => {
    viewer.hovered = null;
    tooltip.hidden = true;
    dirty = true;
  });
  field.addEventListener("click", (event) => {
    viewer.selected = itemAt(event);
    dirty = true;
  });

  function updateInspector() {
    const item = viewer.selected || viewer.hovered;
    $("inspector").innerHTML = item && viewer.frame
      ? describe(item) + (viewer.selected ? "<br><i>Click empty ground or press Escape to let go.</i>" : "")
      : "Hover over a robot or a beacon to see its state; click to keep it here.";
    if (viewer.hovered && !tooltip.hidden) tooltip.innerHTML = describe(viewer.hovered);
  }

  // --- the legend ------------------------------------------------------------------------

  function buildLegend(style) {
    const entries = [
      ["robot", style.robot_foraging, "robot, foraging"],
      ["robot", style.robot_ferrying, "robot, ferrying"],
      ["food", style.food, "ferrying, with a pellet"],
      ["square", style.beacon_deployed, "carries a beacon"],
      ["dot", style.beacon_deployed, "deployed beacon"],
      ["ring", style.beacon_inactive, "inactive beacon"],
      ["dot", style.beacon_disused, "disused beacon"],
      ["lock", style.beacon_locked, "locked beacon"],
      ["line", style.edge, "beacons in range"],
    ];
    const list = $("legend");
    list.textContent = "";
    const ratio = window.devicePixelRatio || 1;
    for (const [shape, colour, text] of entries) {
      const item = document.createElement("li");
      const icon = document.createElement("canvas");
      icon.width = icon.height = 14 * ratio;
      icon.style.width = icon.style.height = "14px";
      const ctx = icon.getContext("2d");
      ctx.scale(ratio, ratio);
      ctx.fillStyle = colour;
      ctx.strokeStyle = colour;
      if (shape === "robot") { circle(ctx, 7, 7, 5.5); ctx.fill(); ctx.strokeStyle = style.robot_edge; ctx.stroke(); }
      else if (shape === "food") {
        circle(ctx, 7, 7, 5.5); ctx.fillStyle = style.robot_ferrying; ctx.fill();
        circle(ctx, 7, 7, 5.5 * style.pellet_radius); ctx.fillStyle = colour; ctx.fill();
      }
      else if (shape === "square") ctx.fillRect(3, 3, 8, 8);
      else if (shape === "dot") { circle(ctx, 7, 7, 4.5); ctx.fill(); }
      else if (shape === "ring") { circle(ctx, 7, 7, 4.5); ctx.lineWidth = 1.5; ctx.stroke(); }
      else if (shape === "lock") { circle(ctx, 7, 7, 3); ctx.fillStyle = style.beacon_deployed; ctx.fill(); circle(ctx, 7, 7, 5.8); ctx.lineWidth = 1.3; ctx.stroke(); }
      else if (shape === "line") { ctx.beginPath(); ctx.moveTo(1, 12); ctx.lineTo(13, 2); ctx.lineWidth = 1.5; ctx.stroke(); }
      item.append(icon, document.createTextNode(text));
      list.append(item);
    }
  }

  // Where a point of the field is on the page, in CSS pixels (for tests and tooltips).
  viewer.clientPoint = function (x, y) {
    if (!geometry) return null;
    const box = field.getBoundingClientRect();
    return [box.left + geometry.x(x) / geometry.ratio, box.top + geometry.y(y) / geometry.ratio];
  };

  // --- the drawing loop ----------------------------------------------------------------

  function tick() {
    if (dirty) {
      dirty = false;
      drawField();
      drawChart();
      updateStatus();
      updateInspector();
    }
    requestAnimationFrame(tick);
  }

  new ResizeObserver(resize).observe(field);
  window.addEventListener("resize", resize);
  connect();
  requestAnimationFrame(tick);
})();
