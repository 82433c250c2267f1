// evabench leaderboard: sorting, filtering and the interval toggle of the index's tables (one per spec, and the
// paper's reported rows). Each table sorts and bolds its worst values on its own. No framework.
(function () {
  "use strict";
  var tables = Array.prototype.slice.call(document.querySelectorAll("table.leaderboard"));
  if (!tables.length) { return; }
  var sortRow = document.getElementById("sort-row");
  var states = tables.map(function () { return { key: null, dir: 1 }; });

  function blocks(table) { return Array.prototype.slice.call(table.tBodies); }

  function valueOf(block, key) {
    if (key === "name") { return block.getAttribute("data-name").toLowerCase(); }
    var cell = block.querySelector('td[data-key~="' + key + '"]');
    var text = cell ? cell.getAttribute("data-value") : "";
    return text ? parseFloat(text) : null;
  }

  function sortBy(table, state, column, header) {
    state.dir = state.key === column ? -state.dir : 1;
    state.key = column;
    var key = column === "name" ? "name" : sortRow.value + "|" + column;
    var sorted = blocks(table).sort(function (a, b) {
      var x = valueOf(a, key), y = valueOf(b, key);
      if (x === null || y === null) { return (x === null) - (y === null); }
      return x < y ? -state.dir : x > y ? state.dir : 0;
    });
    sorted.forEach(function (block) { table.appendChild(block); });
    table.querySelectorAll("thead th[aria-sort]").forEach(function (th) { th.setAttribute("aria-sort", "none"); });
    header.setAttribute("aria-sort", state.dir > 0 ? "ascending" : "descending");
  }

  function markWorst(table) {
    var groups = {};
    blocks(table).forEach(function (block) {
      block.querySelectorAll("td[data-key]").forEach(function (cell) {
        cell.classList.remove("worst");
        var value = cell.getAttribute("data-value");
        if (block.hidden || !value) { return; }
        cell.getAttribute("data-key").split(" ").forEach(function (key) {
          (groups[key] = groups[key] || []).push({ cell: cell, value: parseFloat(value) });
        });
      });
    });
    Object.keys(groups).forEach(function (key) {
      var group = groups[key];
      if (group.length < 2) { return; }
      var top = Math.max.apply(null, group.map(function (g) { return g.value; }));
      group.forEach(function (g) { if (g.value === top) { g.cell.classList.add("worst"); } });
    });
  }

  function filter() {
    var show = {
      verified: document.getElementById("show-verified").checked,
      reported: document.getElementById("show-reported").checked
    };
    tables.forEach(function (table) {
      var shown = 0;
      blocks(table).forEach(function (block) {
        block.hidden = !show[block.getAttribute("data-source")];
        shown += block.hidden ? 0 : 1;
      });
      var section = table.closest("section.board");
      if (section) { section.hidden = shown === 0; }
      markWorst(table);
    });
  }

  tables.forEach(function (table, i) {
    table.querySelectorAll("thead button[data-sort]").forEach(function (button) {
      button.addEventListener("click", function () {
        sortBy(table, states[i], button.getAttribute("data-sort"), button.parentNode);
      });
    });
  });
  document.getElementById("show-verified").addEventListener("change", filter);
  document.getElementById("show-reported").addEventListener("change", filter);
  document.getElementById("show-ci").addEventListener("change", function (event) {
    tables.forEach(function (table) { table.classList.toggle("show-ci", event.target.checked); });
  });
  sortRow.addEventListener("change", function () { states.forEach(function (state) { state.key = null; }); });
}());
