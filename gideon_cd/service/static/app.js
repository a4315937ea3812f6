// The gideon-cd planning page: plain JavaScript over the service's own endpoints.
// POST /v1/plan streams the actions (server-sent events); POST /v1/trace gives the state after
// each step and which goal conjuncts hold; POST /v1/validate judges the finished plan.
"use strict";

const $ = (id) => document.getElementById(id);
const ui = {
  serverInfo: $("server-info"), domainSelect: $("domain-select"), exampleSelect: $("example-select"),
  domainText: $("domain-text"), problemText: $("problem-text"), mode: $("mode"), model: $("model"),
  maxSteps: $("max-steps"), timeLimit: $("time-limit"), token: $("token"), planButton: $("plan-button"),
  stopButton: $("stop-button"), error: $("error"), goals: $("goals"), steps: $("steps"),
  planStatus: $("plan-status"), result: $("result"), state: $("state"), stateTitle: $("state-title"),
};

const page = {
  domains: [],          // GET /v1/domains: [{name, domain, examples: [{name, problem}]}]
  planTakesModel: false, // whether this server's plan request has a "model" field
  actions: [],          // the plan on show: the kept prefix of a replan, then what streamed in
  trace: null,          // the last POST /v1/trace answer for page.actions
  tracing: null,        // the trace request in flight, if any
  traceAgain: false,    // more actions arrived while it was in flight
  selected: null,       // the step whose state is shown (-1: the initial state; null: the latest)
  controller: null,     // aborts the running plan request
};

function headers(extra = {}) {
  const h = { "Content-Type": "application/json", ...extra };
  if (ui.token.value) h.Authorization = `Bearer ${ui.token.value}`;
  return h;
}

async function getJSON(path) {
  const response = await fetch(path, { headers: headers() });
  if (!response.ok) throw await errorOf(response);
  return response.json();
}

async function postJSON(path, body) {
  const response = await fetch(path, { method: "POST", headers: headers(), body: JSON.stringify(body) });
  if (!response.ok) throw await errorOf(response);
  return response.json();
}

async function errorOf(response) {
  try {
    return (await response.json()).error || { message: `HTTP ${response.status}` };
  } catch (_) {
    return { message: `HTTP ${response.status}` };
  }
}

// ------------------------------------------------------------------ start-up

async function init() {
  ui.domainSelect.addEventListener("change", () => chooseDomain(ui.domainSelect.value));
  ui.exampleSelect.addEventListener("change", () => chooseExample(ui.exampleSelect.value));
  ui.planButton.addEventListener("click", () => plan(-1));
  ui.stopButton.addEventListener("click", () => page.controller && page.controller.abort());
  try {
    const [models, domains, spec] = await Promise.all([
      getJSON("/v1/models"), getJSON("/v1/domains"), getJSON("/openapi.json").catch(() => null),
    ]);
    const schema = spec && spec.components && spec.components.schemas && spec.components.schemas.PlanRequest;
    page.planTakesModel = Boolean(schema && schema.properties && schema.properties.model);
    showModels(models.data || []);
    page.domains = domains.data || [];
    for (const d of page.domains) ui.domainSelect.add(new Option(d.name, d.name));
    const known = new Set((models.data || []).flatMap((m) => m.domains || []));
    const first = page.domains.find((d) => known.has(d.name)) || page.domains[0];
    if (first) {
      ui.domainSelect.value = first.name;
      chooseDomain(first.name);
    }
    document.body.dataset.ready = "true";
  } catch (error) {
    showError(error);
  }
}

function showModels(models) {
  ui.model.replaceChildren(...models.map((m) => new Option(m.id, m.id)));
  const names = models.map((m) => `${m.id}${m.domains && m.domains.length ? ` (knows ${m.domains.join(", ")})` : ""}`);
  ui.serverInfo.textContent = `model: ${names.join("; ") || "none"}`;
}

function chooseDomain(name) {
  const domain = page.domains.find((d) => d.name === name);
  ui.exampleSelect.replaceChildren(...(domain ? domain.examples : []).map((e) => new Option(e.name, e.name)));
  ui.exampleSelect.disabled = !domain;
  if (!domain) return;
  ui.domainText.value = domain.domain;
  if (domain.examples.length) chooseExample(domain.examples[0].name);
}

function chooseExample(name) {
  const domain = page.domains.find((d) => d.name === ui.domainSelect.value);
  const example = domain && domain.examples.find((e) => e.name === name);
  if (example) ui.problemText.value = example.problem;
}

// ------------------------------------------------------------------ planning

function taskBody() {
  return { domain: ui.domainText.value, problem: ui.problemText.value };
}

// Plan from the initial state (from = -1) or replan from the state after step `from`, keeping steps 0..from.
async function plan(from) {
  if (page.controller) page.controller.abort();
  const controller = (page.controller = new AbortController());
  hideError();
  delete document.body.dataset.done;
  page.actions = page.actions.slice(0, from + 1);
  page.selected = null;
  renderSteps();
  ui.result.hidden = true;
  const body = { ...taskBody(), mode: ui.mode.value, max_steps: Number(ui.maxSteps.value) || 200 };
  if (Number(ui.timeLimit.value) > 0) body.time_limit = Number(ui.timeLimit.value);
  if (page.planTakesModel && ui.model.value) body.model = ui.model.value;
  if (from >= 0) body.state = stateAfter(from);
  setRunning(true, from >= 0 ? `replanning from step ${from}…` : "planning…");
  let result = null;
  try {
    await refreshTrace();
    const response = await fetch("/v1/plan", {
      method: "POST", headers: headers({ Accept: "text/event-stream" }), body: JSON.stringify(body),
      signal: controller.signal,
    });
    if (!response.ok) throw await errorOf(response);
    for await (const event of serverEvents(response)) {
      if (event.type === "action") {
        page.actions.push(event.action);
        renderSteps();
        refreshTrace();
      } else if (event.type === "result") {
        result = event;
      } else if (event.type === "error") {
        throw event.error;
      }
    }
    await refreshTrace();
    await showResult(result);
  } catch (error) {
    if (error.name === "AbortError") ui.planStatus.textContent = "stopped";
    else showError(error);
  } finally {
    if (page.controller === controller) {
      page.controller = null;
      setRunning(false);
    }
  }
}

// The JSON of each `data:` field of a server-sent event stream, as it arrives.
async function* serverEvents(response) {
  const reader = response.body.getReader();
  const decoder = new TextDecoder();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) break;
    buffer += decoder.decode(value, { stream: true });
    let end;
    while ((end = buffer.indexOf("\n\n")) >= 0) {
      const block = buffer.slice(0, end);
      buffer = buffer.slice(end + 2);
      const data = block.split("\n").filter((l) => l.startsWith("data:")).map((l) => l.slice(5).trim()).join("\n");
      if (data) yield JSON.parse(data);
    }
  }
}

function setRunning(running, status = "") {
  ui.planButton.disabled = running;
  ui.stopButton.disabled = !running;
  document.body.dataset.running = running ? "true" : "false";
  if (status) ui.planStatus.textContent = status;
  if (!running) renderSteps(); // the replan buttons come back
}

async function showResult(result) {
  const plan = page.actions.map((a) => `${a}\n`).join("");
  const verdict = await postJSON("/v1/validate", { ...taskBody(), plan });
  ui.result.hidden = false;
  ui.result.className = verdict.valid ? "valid" : "invalid";
  const status = result ? result.status : "ended";
  ui.result.textContent = `${status}: ${verdict.summary}`;
  ui.planStatus.textContent = `${status}, ${page.actions.length} steps`;
  document.body.dataset.done = "true";
}

// ------------------------------------------------------------------ states and goals

// Trace page.actions (one request at a time; actions arriving meanwhile are traced right after).
function refreshTrace() {
  if (page.tracing) {
    page.traceAgain = true;
    return page.tracing;
  }
  const plan = page.actions.map((a) => `${a}\n`).join("");
  page.tracing = postJSON("/v1/trace", { ...taskBody(), plan })
    .then((trace) => {
      page.trace = trace;
      renderSteps();
    })
    .finally(() => {
      page.tracing = null;
      if (page.traceAgain) {
        page.traceAgain = false;
        return refreshTrace();
      }
    });
  return page.tracing;
}

function snapshot(index) {
  const trace = page.trace;
  if (!trace) return null;
  if (index < 0) return trace.initial;
  return trace.steps[index] || null;
}

function stateAfter(index) {
  const shot = snapshot(index);
  if (!shot) throw { message: `the state after step ${index} is not known yet` };
  return shot.state;
}

function renderSteps() {
  const trace = page.trace;
  const rows = page.actions.map((action, i) => {
    const li = document.createElement("li");
    li.dataset.index = String(i);
    const traced = trace && trace.steps[i] && trace.steps[i].action === action;
    li.className = traced ? "traced" : "pending";
    if (shownIndex() === i) li.classList.add("selected");
    const text = document.createElement("code");
    text.textContent = action;
    text.addEventListener("click", () => select(i));
    const replan = document.createElement("button");
    replan.type = "button";
    replan.className = "replan";
    replan.textContent = "replan from here";
    replan.disabled = !traced || document.body.dataset.running === "true";
    replan.addEventListener("click", () => plan(i));
    li.append(text, replan);
    return li;
  });
  ui.steps.replaceChildren(...rows);
  renderState();
}

function shownIndex() {
  if (page.selected !== null) return page.selected;
  const trace = page.trace;
  return trace ? trace.steps.length - 1 : -1;
}

function select(index) {
  page.selected = page.selected === index ? null : index;
  renderSteps();
}

function renderState() {
  const trace = page.trace;
  if (!trace) {
    ui.goals.replaceChildren();
    ui.state.replaceChildren();
    return;
  }
  const index = shownIndex();
  const shot = snapshot(index) || trace.initial;
  ui.stateTitle.textContent = index < 0 ? "(initial)" : `(after step ${index})`;
  ui.goals.replaceChildren(...trace.goals.map((goal, i) => {
    const li = document.createElement("li");
    li.className = shot.goals[i] ? "met" : "unmet";
    li.textContent = goal;
    return li;
  }));
  const added = new Set(shot.added);
  const facts = shot.state.map((fact) => item(fact, added.has(fact) ? "added" : ""));
  ui.state.replaceChildren(...facts, ...shot.deleted.map((fact) => item(fact, "deleted")));
}

function item(text, className) {
  const li = document.createElement("li");
  li.textContent = text;
  if (className) li.className = className;
  return li;
}

// ------------------------------------------------------------------ errors

function showError(error) {
  const where = [error.file, error.line, error.column].filter((x) => x !== undefined && x !== null).join(":");
  const path = error.json_path ? ` at ${error.json_path}` : "";
  ui.error.hidden = false;
  ui.error.textContent = `${where ? `${where}: ` : ""}${error.message || String(error)}${path}`;
  ui.planStatus.textContent = "error";
  const area = error.file === "<problem>" ? ui.problemText : error.file === "<domain>" ? ui.domainText : null;
  if (area && error.line) markLine(area, error.line, error.column || 1);
}

function hideError() {
  ui.error.hidden = true;
  ui.error.textContent = "";
  ui.problemText.classList.remove("bad");
  ui.domainText.classList.remove("bad");
}

// Select the erroneous place in a PDDL editor, so its line is in view.
function markLine(area, line, column) {
  const lines = area.value.split("\n");
  let start = 0;
  for (let i = 0; i < line - 1 && i < lines.length; i++) start += lines[i].length + 1;
  const here = lines[line - 1] || "";
  area.classList.add("bad");
  area.focus();
  area.setSelectionRange(start + Math.max(0, column - 1), start + here.length);
  const lineHeight = parseFloat(getComputedStyle(area).lineHeight) || 16;
  area.scrollTop = Math.max(0, (line - 3) * lineHeight); // approximate where lines wrap, but in view
}

init();
