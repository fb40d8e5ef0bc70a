// brdffit's interactive BRDF viewer. Every model value comes from a table that brdffit
// computed (brdffit/_viewer/tables.py); this file only interpolates it, with the scheme of
// tables.interpolate (trilinear over (sqrt(θh/90°), θd, φd) cell centres), draws, and
// answers the pointer. No network: the data is window.BRDFFIT_VIEWER (viewer/data.js).
(function () {
  "use strict";
  const D = window.BRDFFIT_VIEWER;
  if (!D) { return; }
  const HALF_PI = Math.PI / 2, DEG = Math.PI / 180;
  const EPS_NORM_SQRT = 1e-15; // brdffit._geometry: sqrt(EPS_NORM)
  const LOG_DECADES = 4; // log axis: at most 4 decades below the top value
  const CHANNEL_COLOURS = ["#d62728", "#2ca02c", "#1f77b4", "#9467bd", "#8c564b", "#e377c2",
    "#7f7f7f", "#bcbd22"];

  function decode(a) {
    const bin = atob(a.f32);
    const bytes = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) { bytes[i] = bin.charCodeAt(i); }
    return { data: new Float32Array(bytes.buffer), shape: a.shape };
  }

  // -- the tables and their interpolation (tables.interpolate, value for value) -------------
  function makeTable(t, period) {
    const d = decode(t);
    return { v: d.data, nh: d.shape[0], nd: d.shape[1], np: d.shape[2], c: d.shape[3],
             period: period * DEG };
  }

  function halfDiff(wi, wo) { // brdffit._geometry.to_half_diff_np
    let hx = wi[0] + wo[0], hy = wi[1] + wo[1], hz = wi[2] + wo[2];
    const n = Math.hypot(hx, hy, hz);
    if (n > EPS_NORM_SQRT) { hx /= n; hy /= n; hz /= n; } else { hx = 0; hy = 0; hz = 1; }
    const th = Math.atan2(Math.hypot(hx, hy), hz), ph = Math.atan2(hy, hx);
    let c = Math.cos(-ph), s = Math.sin(-ph);
    const x = c * wi[0] - s * wi[1], y = s * wi[0] + c * wi[1], z = wi[2];
    c = Math.cos(-th); s = Math.sin(-th);
    const dx = c * x + s * z, dz = -s * x + c * z;
    return [th, Math.atan2(Math.hypot(dx, y), dz), Math.atan2(y, dx)];
  }

  function mod(a, p) { const r = a % p; return r < 0 ? r + p : r; }

  function interpolate(T, wi, wo, out) {
    const C = T.c;
    if (wi[2] <= 0 || wo[2] <= 0) { for (let j = 0; j < C; j++) { out[j] = 0; } return out; }
    const [th, td, pd] = halfDiff(wi, wo);
    const x = [Math.sqrt(Math.min(Math.max(th / HALF_PI, 0), 1)) * T.nh - 0.5,
               Math.min(Math.max(td / HALF_PI, 0), 1) * T.nd - 0.5,
               mod(pd, T.period) / T.period * T.np - 0.5];
    const lo = x.map(Math.floor), fr = x.map((v, k) => v - lo[k]);
    const num = new Float64Array(C), den = new Float64Array(C);
    for (let corner = 0; corner < 8; corner++) {
      const b0 = corner & 1, b1 = (corner >> 1) & 1, b2 = (corner >> 2) & 1;
      const ih = Math.min(Math.max(lo[0] + b0, 0), T.nh - 1);
      const id = Math.min(Math.max(lo[1] + b1, 0), T.nd - 1);
      const ip = mod(lo[2] + b2, T.np);
      const w = (b0 ? fr[0] : 1 - fr[0]) * (b1 ? fr[1] : 1 - fr[1]) * (b2 ? fr[2] : 1 - fr[2]);
      const base = ((ih * T.nd + id) * T.np + ip) * C;
      for (let j = 0; j < C; j++) {
        const v = T.v[base + j];
        if (Number.isFinite(v)) { num[j] += v * w; den[j] += w; }
      }
    }
    const oh = Math.min(Math.max(Math.floor(x[0] + 0.5), 0), T.nh - 1);
    const od = Math.min(Math.max(Math.floor(x[1] + 0.5), 0), T.nd - 1);
    const op = mod(Math.floor(x[2] + 0.5), T.np);
    const own = ((oh * T.nd + od) * T.np + op) * C;
    for (let j = 0; j < C; j++) {
      out[j] = (Number.isFinite(T.v[own + j]) && den[j] > 0) ? num[j] / Math.max(den[j], 1e-300)
        : NaN;
    }
    return out;
  }

  // the page's in-plane curve: tables.curve_directions
  function curveDirections(thetaI, phi, thetaO) {
    const ti = thetaI * DEG, a = Math.abs(thetaO) * DEG;
    const po = (thetaO >= 0 ? phi + 180 : phi) * DEG;
    return [[Math.sin(ti), 0, Math.cos(ti)],
            [Math.sin(a) * Math.cos(po), Math.sin(a) * Math.sin(po), Math.cos(a)]];
  }

  // -- state ------------------------------------------------------------------------------
  const models = D.models.map((m) => ({ meta: m, T: makeTable(m.table, m.phi_d_period),
                                        res: decode(m.residuals.mean),
                                        cnt: decode(m.residuals.count) }));
  const measuredT = makeTable(D.measured.table, D.measured.phi_d_period);
  const geo = decode(D.samples.geometry).data, vals = decode(D.samples.values).data;
  const nChan = D.channels.length, nSamples = D.samples.n_shown;
  const S = { model: 0, channel: 0, thetaI: 30, phi: 0, log: true,
              light: normalise([-0.45, 0.45, 0.77]) };
  const $ = (id) => document.getElementById(id);

  function normalise(v) { const n = Math.hypot(v[0], v[1], v[2]); return v.map((x) => x / n); }

  function curve() {
    const T = models[S.model].T, out = new Float64Array(T.c);
    const thetaO = D.curve_theta_o, values = [];
    for (const t of thetaO) {
      const [wi, wo] = curveDirections(S.thetaI, S.phi, t);
      values.push(interpolate(T, wi, wo, out)[S.channel]);
    }
    return { theta_i: S.thetaI, phi: S.phi, channel: D.channels[S.channel],
             model: models[S.model].meta.name, theta_o: thetaO.slice(), values };
  }

  // samples near the plotted plane: (signed θo, f, nearness in [0, 1]); in θi, those
  // within the tolerance of the nearest measured incidence angle
  function nearSamples() {
    const [tolP] = D.slice_tol_deg.slice(1), out = [];
    let gap = Infinity;
    for (let k = 0; k < nSamples; k++) { gap = Math.min(gap, Math.abs(geo[3 * k] - S.thetaI)); }
    const tolT = D.slice_tol_deg[0] + (Number.isFinite(gap) ? gap : 0);
    S.nearestGap = gap;
    for (let k = 0; k < nSamples; k++) {
      const ti = geo[3 * k], dp = geo[3 * k + 1], to = geo[3 * k + 2];
      const v = vals[k * nChan + S.channel];
      if (!Number.isFinite(v)) { continue; }
      const dt = Math.abs(ti - S.thetaI);
      if (dt > tolT) { continue; }
      const fwd = Math.abs(mod(dp - S.phi - 180 + 180, 360) - 180); // to φ + 180°
      const back = Math.abs(mod(dp - S.phi + 180, 360) - 180); // to φ
      const nearPole = to < tolP / 2; // θo ≈ 0: the azimuth hardly matters
      const dA = Math.min(fwd, back);
      if (dA > tolP && !nearPole) { continue; }
      const signed = fwd <= back ? to : -to;
      out.push([signed, v, Math.max(dt / tolT, nearPole ? 0 : dA / tolP)]);
    }
    return out;
  }

  // -- drawing ----------------------------------------------------------------------------
  function yScale(values, h, pad) {
    let top = 0, bottom = Infinity;
    for (const v of values) {
      if (Number.isFinite(v) && v > top) { top = v; }
      if (Number.isFinite(v) && v > 0 && v < bottom) { bottom = v; }
    }
    if (!(top > 0)) { top = 1; }
    top *= 1.1;
    if (S.log) { // from just below the smallest positive value, at most LOG_DECADES down
      const hi = Math.log10(top);
      const lo = Math.max(hi - LOG_DECADES, Math.log10(Math.min(bottom, top)) - 0.1);
      return { f: (v) => h - pad - (Math.max(Math.log10(Math.max(v, 1e-300)), lo) - lo) /
        (hi - lo) * (h - 2 * pad), lo, hi, top };
    }
    return { f: (v) => h - pad - v / top * (h - 2 * pad), lo: 0, hi: top, top };
  }

  function drawInPlane(c, pts) {
    const cv = $("bv-inplane"), g = cv.getContext("2d"), W = cv.width, H = cv.height, P = 36;
    g.clearRect(0, 0, W, H);
    g.fillStyle = "#fff"; g.fillRect(0, 0, W, H);
    const ys = yScale(c.values.concat(pts.map((p) => p[1])), H, P);
    const X = (t) => P + (t + 90) / 180 * (W - 2 * P);
    g.strokeStyle = "#999"; g.lineWidth = 1; g.strokeRect(P, P, W - 2 * P, H - 2 * P);
    g.fillStyle = "#333"; g.font = "11px sans-serif";
    for (let t = -90; t <= 90; t += 30) { g.fillText(String(t), X(t) - 8, H - P + 14); }
    g.fillText("θo (°)", W / 2 - 15, H - 6);
    const ticks = S.log ? [ys.lo, (ys.lo + ys.hi) / 2, ys.hi].map((e) => Math.pow(10, e))
      : [0, ys.top / 2, ys.top];
    for (const v of ticks) { g.fillText(v.toPrecision(2), 2, ys.f(v) + 4); }
    g.fillText("f_r (1/sr)" + (S.log ? ", log" : ""), P, P - 8);
    g.strokeStyle = "#bbb"; g.setLineDash([3, 3]);
    g.beginPath(); g.moveTo(X(S.thetaI), P); g.lineTo(X(S.thetaI), H - P); g.stroke();
    g.setLineDash([]);
    const col = CHANNEL_COLOURS[S.channel % CHANNEL_COLOURS.length];
    for (const [t, v, near] of pts) {
      g.beginPath(); g.arc(X(t), ys.f(v), 3, 0, 2 * Math.PI);
      g.strokeStyle = col; g.fillStyle = col;
      if (near <= 0.5) { g.fill(); } else { g.stroke(); }
    }
    g.strokeStyle = "#000"; g.lineWidth = 2; g.beginPath();
    let pen = false;
    c.theta_o.forEach((t, i) => {
      const v = c.values[i];
      if (!Number.isFinite(v)) { pen = false; return; }
      if (pen) { g.lineTo(X(t), ys.f(v)); } else { g.moveTo(X(t), ys.f(v)); pen = true; }
    });
    g.stroke();
    return ys;
  }

  function drawPolar(c, pts, ys) {
    const cv = $("bv-polar"), g = cv.getContext("2d"), W = cv.width, H = cv.height;
    const cx = W / 2, cy = H - 20, R = Math.min(W / 2, H) - 30;
    g.fillStyle = "#fff"; g.fillRect(0, 0, W, H);
    const r = (v) => S.log ? Math.max(0, (Math.log10(Math.max(v, 1e-300)) - ys.lo) /
      (ys.hi - ys.lo)) * R : v / ys.top * R;
    const at = (t, rad) => [cx + rad * Math.sin(t * DEG), cy - rad * Math.cos(t * DEG)];
    g.strokeStyle = "#ddd";
    for (const k of [0.25, 0.5, 0.75, 1]) {
      g.beginPath(); g.arc(cx, cy, k * R, Math.PI, 2 * Math.PI); g.stroke();
    }
    g.beginPath(); g.moveTo(cx - R, cy); g.lineTo(cx + R, cy); g.moveTo(cx, cy);
    g.lineTo(cx, cy - R); g.stroke();
    const [lx, ly] = at(-S.thetaI, R); // the light sits on the θo < 0 side of the plane
    g.strokeStyle = "#e8a000"; g.lineWidth = 2; g.beginPath(); g.moveTo(lx, ly);
    g.lineTo(cx, cy); g.stroke(); g.lineWidth = 1;
    const col = CHANNEL_COLOURS[S.channel % CHANNEL_COLOURS.length];
    g.fillStyle = col;
    for (const [t, v] of pts) {
      const [x, y] = at(t, r(v)); g.beginPath(); g.arc(x, y, 2.5, 0, 2 * Math.PI); g.fill();
    }
    g.strokeStyle = "#000"; g.lineWidth = 2; g.beginPath();
    let pen = false;
    c.theta_o.forEach((t, i) => {
      const v = c.values[i];
      if (!Number.isFinite(v)) { pen = false; return; }
      const [x, y] = at(t, r(v));
      if (pen) { g.lineTo(x, y); } else { g.moveTo(x, y); pen = true; }
    });
    g.stroke(); g.lineWidth = 1;
  }

  function srgb(x) {
    x = Math.min(Math.max(x, 0), 1);
    return 255 * (x <= 0.0031308 ? 12.92 * x : 1.055 * Math.pow(x, 1 / 2.4) - 0.055);
  }

  // a unit sphere under an orthographic camera (+z) and a point light of radiance π, so a
  // white Lambertian facing it reflects 1 (as brdffit._render's renders); linear sRGB
  // radiance per pixel, NaN where the BRDF is undefined (no data near), null outside
  function renderSphere(T, N) {
    const out = new Float64Array(T.c), L = S.light, px_ = [];
    let covered = 0, lit = 0, peak = 0;
    for (let py = 0; py < N; py++) {
      for (let px = 0; px < N; px++) {
        const x = -1 + (px + 0.5) * 2 / N, y = 1 - (py + 0.5) * 2 / N, r2 = x * x + y * y;
        if (r2 >= 1) { px_.push(null); continue; }
        const n = [x, y, Math.sqrt(1 - r2)]; // Duff et al. 2017 frame, as shading_frames
        const sign = n[2] >= 0 ? 1 : -1, a = -1 / (sign + n[2]), b = n[0] * n[1] * a;
        const t = [1 + sign * n[0] * n[0] * a, sign * b, -sign * n[0]];
        const bt = [b, sign + n[1] * n[1] * a, -n[1]];
        const loc = (w) => [w[0] * t[0] + w[1] * t[1] + w[2] * t[2],
          w[0] * bt[0] + w[1] * bt[1] + w[2] * bt[2], w[0] * n[0] + w[1] * n[1] + w[2] * n[2]];
        const wi = loc(L), wo = loc([0, 0, 1]);
        const rgb = [0, 0, 0];
        if (wi[2] > 0) {
          lit++;
          interpolate(T, wi, wo, out);
          let ok = true;
          for (let j = 0; j < T.c; j++) {
            if (!Number.isFinite(out[j])) { ok = false; break; }
            for (let k = 0; k < 3; k++) { rgb[k] += out[j] * D.rgb[j][k] * Math.PI * wi[2]; }
          }
          if (!ok) { px_.push(NaN); continue; }
          covered++;
          peak = Math.max(peak, rgb[0], rgb[1], rgb[2]);
        }
        px_.push(rgb);
      }
    }
    return { px: px_, coverage: lit ? covered / lit : 0, peak };
  }

  function paintSphere(id, r, exposure) {
    const cv = $(id), g = cv.getContext("2d"), N = cv.width, img = g.createImageData(N, N);
    r.px.forEach((rgb, i) => {
      const o = 4 * i, px = i % N, py = Math.floor(i / N);
      let v;
      if (rgb === null) { v = [255, 255, 255]; } else if (Number.isNaN(rgb)) {
        const chk = ((px >> 3) + (py >> 3)) & 1 ? 170 : 200; v = [chk, chk, chk];
      } else { v = rgb.map((x) => srgb(x * exposure)); }
      img.data[o] = v[0]; img.data[o + 1] = v[1]; img.data[o + 2] = v[2]; img.data[o + 3] = 255;
    });
    g.putImageData(img, 0, 0);
  }

  function diverging(v, lim) {
    const s = Math.max(-1, Math.min(1, v / lim));
    return s >= 0 ? [255, 255 * (1 - s), 255 * (1 - s)] : [255 * (1 + s), 255 * (1 + s), 255];
  }

  function drawResidual() {
    const m = models[S.model], B = m.meta.residuals.bins, cv = $("bv-residual");
    const g = cv.getContext("2d"), W = cv.width, cell = W / B;
    let lim = 0;
    for (let i = 0; i < B * B; i++) {
      const v = m.res.data[i * nChan + S.channel];
      if (Number.isFinite(v)) { lim = Math.max(lim, Math.abs(v)); }
    }
    lim = lim || 1;
    g.fillStyle = "#eee"; g.fillRect(0, 0, W, W);
    for (let i = 0; i < B; i++) {
      for (let j = 0; j < B; j++) { // rows θh (x), columns θd (y, up)
        const v = m.res.data[(i * B + j) * nChan + S.channel];
        if (!Number.isFinite(v)) { continue; }
        const [r, gg, b] = diverging(v, lim);
        g.fillStyle = `rgb(${r | 0},${gg | 0},${b | 0})`;
        g.fillRect(i * cell, W - (j + 1) * cell, Math.ceil(cell), Math.ceil(cell));
      }
    }
    $("bv-res-label").textContent = `${m.meta.residuals.label}; θh → right, θd ↑ (0–90°); ` +
      `colour limit ±${lim.toPrecision(3)}`;
  }

  function residualAt(ev) {
    const m = models[S.model], B = m.meta.residuals.bins, cv = $("bv-residual");
    const rect = cv.getBoundingClientRect();
    const i = Math.floor((ev.clientX - rect.left) / rect.width * B);
    const j = Math.floor((1 - (ev.clientY - rect.top) / rect.height) * B);
    if (i < 0 || j < 0 || i >= B || j >= B) { return; }
    const v = m.res.data[(i * B + j) * nChan + S.channel];
    const n = m.cnt.data[(i * B + j) * nChan + S.channel];
    const w = 90 / B;
    $("bv-res-value").textContent = `θh ${i * w}–${(i + 1) * w}°, θd ${j * w}–${(j + 1) * w}°: ` +
      (Number.isFinite(v) ? `mean residual ${v.toPrecision(4)} (${n} values)` : "no data");
  }

  function esc(s) {
    return String(s).replace(/[&<>"']/g, (ch) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;",
      '"': "&quot;", "'": "&#39;" }[ch]));
  }

  function drawTables() {
    const m = models[S.model].meta, st = m.stats;
    $("bv-model-name").textContent = m.name + (m.rank ? ` (rank ${m.rank})` : "");
    const rows = m.params.map((p) => `<tr><td>${esc(p.name)}</td><td>${esc(p.value)}</td>` +
      `<td>${esc(p.stderr)}</td><td>${esc(p.unit)}</td><td>${p.fixed ? "yes" : ""}</td></tr>`);
    const fmt = (v) => (typeof v === "number" ? v.toPrecision(5) : (v === null ? "—" : esc(v)));
    $("bv-params").innerHTML = `<table><thead><tr><th>parameter</th><th>value</th>` +
      `<th>± stderr (1σ)</th><th>unit</th><th>fixed</th></tr></thead><tbody>${rows.join("")}` +
      `</tbody></table><p class="bv-note">${esc(m.errors)}. ${m.converged ? "Converged" :
        "Did not converge"}: ${esc(m.status)}. Loss ${esc(st.loss)}; cost ${fmt(st.cost)}, ` +
      `rmse ${fmt(st.rmse)}, reduced χ² ${fmt(st.reduced_chi2)}, AIC ${fmt(st.aic)}, ` +
      `BIC ${fmt(st.bic)}; ${st.n_samples} values, ${st.n_params} free parameters.` +
      (m.scale ? ` Values of unknown scale: ${esc(m.scale)}; the plots show the fitted signal.`
        : "") + "</p>";
    $("bv-warnings").innerHTML = m.warnings.length ? `<h4 class="bad">Warnings ` +
      `(${m.warnings.length})</h4><ul class="warnings">${m.warnings.map((w) =>
        `<li>${esc(w)}</li>`).join("")}</ul>` : "<p class='bv-note'>The fit raised no warnings.</p>";
    const e = m.error, smp = D.samples, T = models[S.model].T;
    $("bv-notes").innerHTML = `Model values: brdffit's own evaluation of ${esc(m.name)} on a ` +
      `${T.nh}×${T.nd}×${T.np} table over (√(θh/90°), θd, φd ∈ [0°, ${m.phi_d_period}°)), ` +
      `interpolated trilinearly in the page. <span id="bv-error">Interpolation error along ` +
      `the in-plane curves (relative, |f̃ − f| / max(|f|, ${e.floor} f_max), ${e.n_probes} ` +
      `probe values): max <b data-error-inner="${e.max_inner}">${e.max_inner}</b> for θi, θo ` +
      `≤ ${e.inner_deg}°; max <b data-error-max="${e.max}">${e.max}</b> over all (grazing ` +
      `peaks); 99th percentile ${e.p99.toPrecision(2)}, median ${e.median.toPrecision(2)}.` +
      `</span> Samples: ${smp.n_shown === smp.n_total ? `all ${smp.n_total}` :
        `<b>subsampled</b>: ${smp.n_shown} of ${smp.n_total} (seeded random subset, seed ` +
        `${smp.seed})`} in the plots; channels: ${D.channels.length === D.channels_total ?
        "all" : `<b>${D.channels.length} of ${D.channels_total}</b>, evenly chosen`}. ` +
      `Measured sphere: the measurement interpolated on a ${D.measured.bins.join("×")} grid ` +
      `(${(100 * D.measured.coverage).toFixed(0)}% of cells with data near).`;
  }

  function lightText(covM) {
    const L = S.light, th = Math.acos(L[2]) / DEG, ph = Math.atan2(L[1], L[0]) / DEG;
    $("bv-light").textContent = `Light direction (world, camera along +z): θ ${th.toFixed(1)}°` +
      `, φ ${ph.toFixed(1)}°; point light; measured data cover ` +
      `${(100 * covM).toFixed(0)}% of the lit sphere; exposure ×${S.exposure.toPrecision(3)} ` +
      `(both spheres), sRGB.`;
  }

  function draw() {
    $("bv-theta-out").textContent = S.thetaI;
    $("bv-phi-out").textContent = S.phi;
    const c = curve(), pts = nearSamples();
    const ys = drawInPlane(c, pts);
    drawPolar(c, pts, ys);
    drawResidual();
    drawTables();
    drawSpheres();
    $("bv-tol").textContent = `θi within ${D.slice_tol_deg[0]}° of the nearest measured ` +
      `incidence (${S.nearestGap.toFixed(1)}° from the slider), azimuth ± ` +
      `${D.slice_tol_deg[1]}°; ${pts.length} samples`;
  }

  // one exposure for both spheres: the fitted sphere's brightest pixel at display white
  // when it is brighter than white or darker than a tenth of it, else 1
  function drawSpheres() {
    const N = $("bv-sphere-model").width;
    const fit = renderSphere(models[S.model].T, N), meas = renderSphere(measuredT, N);
    const exposure = fit.peak > 1 || (fit.peak > 0 && fit.peak < 0.1) ? 1 / fit.peak : 1;
    paintSphere("bv-sphere-model", fit, exposure);
    paintSphere("bv-sphere-measured", meas, exposure);
    S.exposure = exposure;
    lightText(meas.coverage);
  }

  // -- controls ---------------------------------------------------------------------------
  function init() {
    const sm = $("bv-model"), sc = $("bv-channel");
    D.models.forEach((m, i) => sm.add(new Option(m.rank ? `${m.rank}. ${m.name}` : m.name, i)));
    D.channels.forEach((ch, i) => sc.add(new Option(ch, i)));
    sm.addEventListener("change", () => { S.model = +sm.value; draw(); });
    sc.addEventListener("change", () => { S.channel = +sc.value; draw(); });
    $("bv-theta").addEventListener("input", (e) => { S.thetaI = +e.target.value; draw(); });
    $("bv-phi").addEventListener("input", (e) => { S.phi = +e.target.value; draw(); });
    $("bv-log").addEventListener("change", (e) => { S.log = e.target.checked; draw(); });
    $("bv-residual").addEventListener("mousemove", residualAt);
    for (const id of ["bv-sphere-model", "bv-sphere-measured"]) {
      const cv = $(id);
      let down = false;
      const move = (ev) => {
        const r = cv.getBoundingClientRect();
        const x = (ev.clientX - r.left) / r.width * 2 - 1, y = 1 - (ev.clientY - r.top) / r.height * 2;
        const r2 = x * x + y * y;
        if (r2 >= 1) { return; }
        S.light = [x, y, Math.sqrt(1 - r2)];
        drawSpheres();
      };
      cv.addEventListener("mousedown", (ev) => { down = true; move(ev); });
      cv.addEventListener("mousemove", (ev) => { if (down) { move(ev); } });
      window.addEventListener("mouseup", () => { down = false; });
    }
    S.thetaI = +$("bv-theta").value;
    S.phi = +$("bv-phi").value;
    S.log = $("bv-log").checked;
    draw();
  }

  window.brdfViewer = {
    curve, state: S,
    interpolate: (i, wi, wo) => Array.from(interpolate(models[i].T, wi, wo,
      new Float64Array(models[i].T.c))),
    redraw: draw,
  };
  init();
})();
