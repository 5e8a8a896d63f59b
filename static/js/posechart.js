// The pose error of a camera's checks over time as an inline SVG chart: the measured error
// (the largest axis, degrees) as points joined by a line, the drift threshold as a dashed
// line, checks with no estimate as ticks on the time axis. Colours are the stylesheet's
// (static/css/pose.css classes); text nodes only.
import { when, whenShort } from "./dom.js";
import { t } from "./i18n.js";

const NS = "http://www.w3.org/2000/svg";
const W = 360;
const H = 150;
const PAD = { left: 44, right: 10, top: 12, bottom: 24 };

function svg(tag, attrs = {}, ...children) {
  const e = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) if (v !== undefined && v !== null) e.setAttribute(k, String(v));
  for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c ?? "")));
  return e;
}

// a round upper bound for the axis: 1, 2 or 5 times a power of ten
export function niceCeil(x) {
  if (!(x > 0)) return 1;
  const p = 10 ** Math.floor(Math.log10(x));
  return [1, 2, 5, 10].map((m) => m * p).find((v) => v >= x * (1 - 1e-9));
}

const deg = (x, d = 2) => `${x.toFixed(d)}°`;

// the chart of `history` (checks, newest first) against `threshold` degrees
export function chart(history, threshold) {
  const checks = [...history].reverse(); // oldest first
  const at = (c) => Date.parse(c.captured_at);
  const measured = checks.filter((c) => c.error_deg != null);
  const top = niceCeil(Math.max(threshold * 1.5, ...measured.map((c) => c.error_deg * 1.1)));
  const x0 = PAD.left;
  const x1 = W - PAD.right;
  const y0 = H - PAD.bottom;
  const y1 = PAD.top;
  const times = checks.map(at);
  const [tmin, tmax] = [Math.min(...times), Math.max(...times)];
  const x = (c) => (tmax > tmin ? x0 + ((at(c) - tmin) / (tmax - tmin)) * (x1 - x0) : (x0 + x1) / 2);
  const y = (v) => y0 - (Math.min(v, top) / top) * (y0 - y1);
  const root = svg("svg", {
    id: "pose-chart", class: "pose-chart-svg", viewBox: `0 0 ${W} ${H}`, role: "img",
    "aria-label": t("pose.chart_label", { n: measured.length, threshold: deg(threshold) }),
    "data-points": measured.length, "data-checks": checks.length, "data-top": top,
  });
  for (const v of [0, top / 2, top]) {
    root.append(svg("line", { class: "pose-grid", x1: x0, x2: x1, y1: y(v), y2: y(v) }),
      svg("text", { class: "pose-axis", x: x0 - 4, y: y(v) + 4, "text-anchor": "end" }, deg(v, top < 0.1 ? 3 : 2)));
  }
  root.append(svg("line", { class: "pose-threshold", x1: x0, x2: x1, y1: y(threshold), y2: y(threshold), "data-value": threshold }),
    svg("text", { class: "pose-threshold-label", x: x1, y: y(threshold) - 4, "text-anchor": "end" },
      t("pose.chart_threshold", { n: deg(threshold) })));
  if (!checks.length) {
    root.append(svg("text", { class: "pose-axis", x: (x0 + x1) / 2, y: (y0 + y1) / 2, "text-anchor": "middle" }, t("pose.chart_empty")));
    return root;
  }
  if (measured.length > 1) {
    root.append(svg("polyline", { class: "pose-line", points: measured.map((c) => `${x(c).toFixed(1)},${y(c.error_deg).toFixed(1)}`).join(" ") }));
  }
  for (const c of checks) {
    if (c.error_deg == null) {
      root.append(svg("line", { class: "pose-miss", x1: x(c), x2: x(c), y1: y0 - 6, y2: y0, "data-check": c.id },
        svg("title", {}, `${when(c.captured_at)}: ${t("pose.chart_no_estimate", { reason: c.pose_reason || c.verdict })}`)));
      continue;
    }
    root.append(svg("circle", {
      class: `pose-pt${c.error_deg > threshold ? " over" : ""}`, cx: x(c), cy: y(c.error_deg), r: 3.5,
      "data-check": c.id, "data-error": c.error_deg,
    }, svg("title", {}, `${when(c.captured_at)}: ${deg(c.error_deg, 3)}`)));
  }
  const first = checks[0].captured_at;
  const last = checks[checks.length - 1].captured_at;
  root.append(svg("text", { class: "pose-axis", x: x0, y: H - 6 }, whenShort(first)));
  if (tmax > tmin) root.append(svg("text", { class: "pose-axis", x: x1, y: H - 6, "text-anchor": "end" }, whenShort(last)));
  return root;
}

