// navida-data report: a little vanilla JavaScript, no network. The pages read fine without it.
"use strict";
document.addEventListener("DOMContentLoaded", () => {
  // Overview: filter the episode table.
  const filter = document.getElementById("episode-filter");
  if (filter) {
    const rows = Array.from(document.querySelectorAll("table.episodes tbody tr"));
    const count = document.getElementById("episode-count");
    const update = () => {
      const q = filter.value.trim().toLowerCase();
      let shown = 0;
      for (const r of rows) {
        const ok = !q || r.textContent.toLowerCase().includes(q);
        r.hidden = !ok;
        if (ok) shown += 1;
      }
      count.textContent = `${shown} of ${rows.length} episodes shown`;
    };
    filter.addEventListener("input", update);
    update();
  }
  // Episode page: hovering a frame marks its pose on the path.
  const cursor = document.getElementById("cursor");
  if (cursor) {
    for (const cell of document.querySelectorAll("[data-px]")) {
      const [x, y] = cell.dataset.px.split(",");
      const show = () => {
        cursor.setAttribute("cx", x);
        cursor.setAttribute("cy", y);
        cursor.setAttribute("visibility", "visible");
        for (const c of document.querySelectorAll(".cell.on")) c.classList.remove("on");
        cell.classList.add("on");
      };
      cell.addEventListener("mouseenter", show);
      cell.addEventListener("focus", show);
    }
  }
});
// After everything loaded: say whether every image could be read (a moved or partial copy shows here).
window.addEventListener("load", () => {
  const status = document.getElementById("image-status");
  if (!status) return;
  const imgs = Array.from(document.images);
  const broken = imgs.filter((i) => i.complete && i.naturalWidth === 0);
  if (broken.length) {
    status.textContent = `${broken.length} of ${imgs.length} images failed to load: ${broken[0].getAttribute("src")}`;
    status.className = "bad";
  } else {
    status.textContent = imgs.length ? `all ${imgs.length} images loaded` : "";
  }
});
