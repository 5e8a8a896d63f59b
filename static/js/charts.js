// Alarms per day per mine, last 30 days: stacked bars on a canvas; the legend is DOM text.
import { api } from "./api.js";
import { el } from "./dom.js";
import { t } from "./i18n.js";
import { colour, seriesColours } from "./palette.js";

export async function drawChart(state) {
  const st = await api("/stats/alarms?days=30");
  // the days are the server's (the site's zone, else UTC): say which
  document.getElementById("chart-title").textContent = st.time_zone ? t("charts.title_zone", { zone: st.time_zone }) : t("charts.title");
  const palette = seriesColours();
  const series = (k) => palette[k % palette.length];
  const c = document.getElementById("chart");
  const ctx = c.getContext("2d");
  ctx.clearRect(0, 0, c.width, c.height);
  const n = st.days.length;
  const totals = st.days.map((_, i) => st.series.reduce((s, x) => s + x.counts[i], 0));
  const top = Math.max(1, ...totals);
  const pad = 30;
  const bw = (c.width - 2 * pad) / n;
  ctx.fillStyle = colour("chart-text");
  ctx.font = "12px system-ui";
  ctx.fillText(String(top), 4, pad);
  st.days.forEach((day, i) => {
    let y = c.height - pad;
    st.series.forEach((s, k) => {
      const h = (s.counts[i] / top) * (c.height - 2 * pad);
      ctx.fillStyle = series(k);
      ctx.fillRect(pad + i * bw + 2, y - h, bw - 4, h);
      y -= h;
    });
    if (i % 5 === 0 || i === n - 1) {
      ctx.fillStyle = colour("chart-text");
      ctx.fillText(day.slice(5), pad + i * bw, c.height - 8);
    }
  });
  const legend = document.getElementById("chart-legend");
  legend.replaceChildren(...st.series.map((s, k) => {
    const name = s.mine_id == null ? t("charts.no_mine") : state.mines.get(s.mine_id)?.name ?? `#${s.mine_id}`;
    return el("li", { "data-series": s.mine_id ?? "none" },
      el("span", { class: "sw", style: `background:${series(k)}` }), `${name}: ${s.total}`);
  }));
}
