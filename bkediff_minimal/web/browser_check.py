"""Check a built HTML site the way a reader sees it: every page opened in a real (headless) Chromium, offline.

``python -m bkediff_minimal.web.browser_check _build/html --screenshots _build/screenshots`` checks every page of a
built book and exits non-zero with one line per problem. The site is served on 127.0.0.1; every request for any
other address is aborted and reported, so a page that needs the network (a CDN script, a web font) fails. A page
fails on:

* a console error or an uncaught script error, a local request answered with an error status;
* an image that does not load, an image with neither alt text (a file name is not alt text) nor a caption;
* a formula left untypeset (raw ``\\(``/``\\[`` in the text, a math element MathJax did not typeset) or typeset
  with an error (a MathJax error node, an undefined macro);
* a broken internal link or anchor (the page or the ``#id`` does not exist), a download that is not served
  (``.ipynb`` downloads must be valid notebooks without outputs);
* a dropdown (``<details>``, a toggle admonition) that does not open when clicked;
* content reaching past the right edge of the main column at 1280 px (tables cut off, wide blocks), or a page that
  scrolls horizontally; preformatted code and output blocks scroll by design and are not counted;
* the first screen of a chapter: the first code cell a reader sees must come after the learning goals (the
  admonition titled "Learning goals"; pages in ``goals_exempt`` need none) and have fewer than ``max_first_cell``
  lines.

Chromium is Debian's (``/usr/bin/chromium``), driven by Playwright with no browser download.

Over 400 lines for one reason: every check above runs in one browser session on the same page handle (the
in-page scripts are the bulk of the module); a split would pass the page and the problem list between
modules.
"""
from __future__ import annotations

import argparse
import functools
import http.server
import re
import shutil
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urldefrag, urlsplit

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1280, "height": 800}
MAX_FIRST_CELL = 15
# Folders of a Sphinx build that hold assets, not pages.
ASSET_DIRS = ("_static", "_sources", "_images", "_downloads")


def unavailable_reason() -> str | None:
    """Why the browser check cannot run here (None when it can)."""
    if not CHROMIUM.is_file():
        return f"no Chromium at {CHROMIUM} (apt-get install chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "Playwright is not installed (pip install -r requirements.txt)"
    return None


@dataclass
class PageResult:
    path: str                       # relative to the site root, e.g. "book/01_gaussian_measures.html"
    problems: list[str] = field(default_factory=list)
    links: list[str] = field(default_factory=list)      # same-site links (absolute URLs, fragment kept)
    ids: set[str] = field(default_factory=set)
    screenshot: Path | None = None
    seconds: float = 0.0


@dataclass
class SiteResult:
    pages: list[PageResult]
    problems: list[str]             # every problem, each prefixed with its page
    downloads_checked: int
    seconds: float

    def summary(self) -> str:
        return (f"browser check: {len(self.pages)} pages, {self.downloads_checked} downloads, "
                f"{len(self.problems)} problems, {self.seconds:.1f} s")


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map, ".ipynb": "application/json",
                      ".md": "text/markdown", ".js": "text/javascript", ".woff": "font/woff"}

    def log_message(self, *args):  # no access log on stderr
        pass


class _Server(http.server.ThreadingHTTPServer):
    daemon_threads = True

    def handle_error(self, request, client_address):
        if not isinstance(sys.exc_info()[1], ConnectionError):  # the browser moved on mid-transfer: not a problem
            super().handle_error(request, client_address)


_REFRESH = re.compile(r"""<meta[^>]+http-equiv=["']?refresh["']?[^>]*content=["'][^"']*url=([^"'>]+)""", re.I)


def redirect_target(page: Path) -> str | None:
    """The target of a page that only redirects (``<meta http-equiv="refresh">``, Sphinx's root index.html)."""
    text = page.read_text(encoding="utf-8", errors="replace")[:4000]
    m = _REFRESH.search(text)
    return m.group(1).strip() if m else None


# --- what runs in the page -------------------------------------------------------------------------------------

_JS_WAIT = """async () => {
  await new Promise(r => (document.readyState === 'complete' ? r() : window.addEventListener('load', r)));
  if (window.MathJax && MathJax.startup && MathJax.startup.promise) {
    await Promise.race([MathJax.startup.promise, new Promise(r => setTimeout(r, 20000))]);
  }
  const imgs = [...document.images];
  for (const i of imgs) { if (i.loading === 'lazy') i.loading = 'eager'; }
  await Promise.all(imgs.map(i => i.complete ? null : new Promise(r => {
    i.addEventListener('load', r); i.addEventListener('error', r); setTimeout(r, 10000); })));
  return true;
}"""

_JS_INSPECT = r"""(opts) => {
  const out = {problems: [], links: [], ids: []};
  const p = (m) => out.problems.push(m);
  const main = document.querySelector('.bd-article') || document.querySelector('main') || document.body;
  const short = (s, n = 80) => { s = (s || '').replace(/\s+/g, ' ').trim(); return s.length > n ? s.slice(0, n) + '...' : s; };

  // images: loaded, and with alt text or a caption
  for (const img of document.images) {
    const src = img.getAttribute('src') || '';
    const name = src.startsWith('data:') ? src.slice(0, 30) + '...' : src;
    if (!(img.complete && img.naturalWidth > 0)) p(`image does not load: ${name}`);
    if (!main.contains(img)) continue;
    const alt = (img.getAttribute('alt') || '').trim();
    const fileName = /^[\w.\/%-]+\.(png|jpe?g|gif|svg|webp)$/i.test(alt) || (src && !src.startsWith('data:')
        && alt === decodeURIComponent(src.split('/').pop()));
    const fig = img.closest('figure');
    const cap = fig && fig.querySelector('figcaption') && fig.querySelector('figcaption').textContent.trim();
    if ((!alt || fileName) && !cap) p(`image without alt text or caption: ${name}`);
  }

  // math: nothing left raw, nothing typeset with an error
  const walker = document.createTreeWalker(main, NodeFilter.SHOW_TEXT, {acceptNode: (n) =>
      n.parentElement.closest('pre, code, script, style, textarea, mjx-container, .highlight, mjx-assistive-mml')
        ? NodeFilter.FILTER_REJECT : NodeFilter.FILTER_ACCEPT});
  let raw = 0;
  for (let n = walker.nextNode(); n; n = walker.nextNode()) {
    const t = n.textContent;
    if (/\\\(|\\\[|\\begin\{/.test(t)) { if (raw++ < 3) p(`formula left untypeset: "${short(t, 60)}"`); }
  }
  if (raw > 3) p(`... and ${raw - 3} more untypeset text nodes`);
  for (const el of main.querySelectorAll('.math')) {
    if (!el.querySelector('mjx-container') && !el.closest('mjx-container')) {
      if (raw++ < 6) p(`math element not typeset: "${short(el.textContent, 60)}"`);
    }
  }
  for (const el of document.querySelectorAll('mjx-merror, [data-mjx-error]')) {
    p(`MathJax error: ${short(el.getAttribute('data-mjx-error') || el.textContent, 100)}`);
  }
  if (window.MathJax && MathJax.startup && MathJax.startup.document && MathJax.startup.toMML) {
    for (const item of MathJax.startup.document.math) {
      try {
        const mml = MathJax.startup.toMML(item.root);
        if (/<merror|mathcolor="red"/.test(mml)) p(`MathJax could not typeset: ${short(item.math, 100)}`);
      } catch (e) { /* a math item without a tree */ }
    }
  }

  // links (checked against every page's ids afterwards) and ids
  for (const a of document.querySelectorAll('a[href]')) {
    const h = a.getAttribute('href');
    if (!h || h === '#' || h.startsWith('javascript:') || h.startsWith('mailto:')) continue;
    if (a.href.startsWith(opts.base)) out.links.push(a.href);
  }
  for (const el of document.querySelectorAll('[id]')) out.ids.push(el.id);
  for (const el of document.querySelectorAll('a[name]')) out.ids.push(el.getAttribute('name'));

  // the first code cell a reader sees
  const visible = (el) => el.getClientRects().length > 0 && !el.closest('details:not([open])');
  const inputs = [...main.querySelectorAll('.cell_input')].filter(visible);
  if (inputs.length) {
    const first = inputs[0];
    const pre = first.querySelector('pre');
    const lines = pre ? pre.textContent.replace(/\n+$/, '').split('\n').length : 0;
    if (lines >= opts.maxFirstCell) p(`first visible code cell has ${lines} lines (at most ${opts.maxFirstCell - 1})`
                                      + `: "${short(pre.textContent, 50)}"`);
    if (!opts.goalsExempt) {
      const goals = [...main.querySelectorAll('.admonition')].find(a => {
        const t = a.querySelector('.admonition-title'); return t && /learning goals/i.test(t.textContent); });
      if (!goals) p('a code cell is shown but the page has no "Learning goals" admonition above it');
      else if (!(goals.compareDocumentPosition(first) & Node.DOCUMENT_POSITION_FOLLOWING))
        p(`first visible code cell comes before the learning goals: "${short(pre && pre.textContent, 50)}"`);
    }
  }
  return out;
}"""

_JS_OVERFLOW = r"""() => {
  const out = [];
  const de = document.documentElement;
  if (de.scrollWidth > de.clientWidth + 1) out.push(`page scrolls horizontally (${de.scrollWidth} px > ${de.clientWidth} px)`);
  const main = document.querySelector('.bd-article') || document.querySelector('main') || document.body;
  const right = main.getBoundingClientRect().right;
  const flagged = [];
  for (const el of main.querySelectorAll('*')) {
    if (el.closest('pre, .highlight, mjx-assistive-mml') || flagged.some(f => f.contains(el))) continue;
    const b = el.getBoundingClientRect();
    if (b.width === 0 || b.height === 0) continue;
    if (b.right > right + 2) {
      flagged.push(el);
      const what = el.tagName.toLowerCase() + (el.className && typeof el.className === 'string'
          ? '.' + el.className.trim().split(/\s+/).slice(0, 2).join('.') : '');
      const text = (el.textContent || '').replace(/\s+/g, ' ').trim().slice(0, 40);
      out.push(`${what} reaches ${Math.round(b.right)} px, past the main column's right edge at `
               + `${Math.round(right)} px ("${text}")`);
    }
  }
  return out.slice(0, 5).concat(out.length > 5 ? [`... and ${out.length - 5} more elements past the edge`] : []);
}"""

_JS_DROPDOWNS = """() => {
  const root = document.querySelector('.bd-article') || document.querySelector('main') || document.body;
  const ds = [...root.querySelectorAll('details')].filter(d => !d.parentElement.closest('details'));
  const ts = [...root.querySelectorAll('.admonition.dropdown, .admonition.toggle')];
  return {details: ds.length, toggles: ts.length};
}"""


def _open_dropdowns(page) -> list[str]:
    """Click every top-level <details> summary and every toggle admonition; each must show its content."""
    problems = []
    root = "(document.querySelector('.bd-article') || document.querySelector('main') || document.body)"
    n = page.evaluate(_JS_DROPDOWNS)
    for i in range(n["details"]):
        sel = f"""(() => [...{root}.querySelectorAll('details')]
                   .filter(d => !d.parentElement.closest('details'))[{i}])()"""
        handle = page.evaluate_handle(sel)
        summary = handle.as_element().query_selector(":scope > summary")
        label = (summary.text_content() if summary else "").strip()[:50] or f"details #{i}"
        if handle.evaluate("d => d.open"):
            continue
        try:
            (summary or handle.as_element()).click(timeout=3000)
            page.wait_for_timeout(50)
            ok = handle.evaluate("""d => d.open && [...d.children].some(c => c.tagName !== 'SUMMARY'
                                     && c.getClientRects().length > 0 && c.getBoundingClientRect().height > 0)""")
        except Exception as exc:  # not clickable (hidden, covered)
            ok, label = False, f"{label} ({type(exc).__name__})"
        if not ok:
            problems.append(f'dropdown does not open: "{label}"')
    for i in range(n["toggles"]):
        el = page.evaluate_handle(
            f"[...{root}.querySelectorAll('.admonition.dropdown, .admonition.toggle')][{i}]").as_element()
        title = el.query_selector(".admonition-title")
        label = (title.text_content() if title else "").strip()[:50] or f"toggle #{i}"
        button = el.query_selector("button.toggle-button")
        if button is None:
            problems.append(f'dropdown has no toggle button (its script did not run): "{label}"')
            continue
        try:
            if el.evaluate("e => e.classList.contains('toggle-hidden')"):
                button.click(timeout=3000)
                page.wait_for_timeout(300)  # the toggle animates
            ok = el.evaluate("""e => !e.classList.contains('toggle-hidden') && [...e.children].some(c =>
                                 !c.classList.contains('admonition-title') && c.tagName !== 'BUTTON'
                                 && c.getClientRects().length > 0 && c.getBoundingClientRect().height > 0)""")
        except Exception as exc:
            ok, label = False, f"{label} ({type(exc).__name__})"
        if not ok:
            problems.append(f'dropdown does not open: "{label}"')
    return problems


# --- the site --------------------------------------------------------------------------------------------------

def site_pages(root: Path) -> list[str]:
    """Every HTML page of a built site (relative paths), assets folders excluded."""
    pages = []
    for f in sorted(root.rglob("*.html")):
        rel = f.relative_to(root)
        if rel.parts[0] in ASSET_DIRS or rel.parts[0].startswith("."):
            continue
        pages.append(rel.as_posix())
    return pages


def _check_notebook(text: str) -> str | None:
    """Why `text` is not a valid notebook without outputs (None when it is)."""
    import nbformat

    try:
        nb = nbformat.reads(text, as_version=4)
        nbformat.validate(nb)
    except Exception as exc:
        return f"not a valid notebook ({type(exc).__name__}: {str(exc)[:80]})"
    if not nb.cells:
        return "an empty notebook"  # a page of prose only (the course plan, notation) has markdown cells only
    if any(c.get("outputs") for c in nb.cells if c.cell_type == "code"):
        return "a notebook with outputs (downloads are stripped)"
    return None


def check_site(root: Path | str, *, pages: list[str] | None = None, screenshots: Path | str | None = None,
               goals_exempt: tuple[str, ...] = ("index.html", "genindex.html", "search.html"),
               download_pages: tuple[str, ...] = (), max_first_cell: int = MAX_FIRST_CELL,
               chromium: Path | str = CHROMIUM, log=print) -> SiteResult:
    """Open every page of the site under `root` in headless Chromium, offline, and collect the problems.

    `download_pages`: pages (relative paths) that must offer an ``.ipynb`` and an ``.md`` download.
    `goals_exempt`: pages that may show code without a "Learning goals" admonition above it.
    """
    from playwright.sync_api import sync_playwright

    t_start = time.perf_counter()
    root = Path(root).resolve()
    pages = site_pages(root) if pages is None else list(pages)
    shots = Path(screenshots) if screenshots is not None else None
    if shots is not None:
        if shots.exists():
            shutil.rmtree(shots)
        shots.mkdir(parents=True)
    handler = functools.partial(_QuietHandler, directory=str(root))
    server = _Server(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    base = f"http://127.0.0.1:{server.server_address[1]}/"
    results: list[PageResult] = []
    problems: list[str] = []
    n_downloads = 0
    try:
        with tempfile.TemporaryDirectory(prefix="bkediff_chromium_") as profile, sync_playwright() as pw:
            context = pw.chromium.launch_persistent_context(
                profile, executable_path=str(chromium), headless=True, args=CHROMIUM_ARGS, viewport=VIEWPORT,
                service_workers="block")
            current: dict = {}

            def route(r):
                url = r.request.url
                if url.startswith(base) or url.startswith("data:") or url.startswith("blob:"):
                    r.continue_()
                else:
                    current.setdefault("offsite", []).append(url)
                    r.abort("blockedbyclient")

            context.route("**/*", route)
            page = context.pages[0] if context.pages else context.new_page()
            page.on("console", lambda m: m.type == "error" and current.setdefault("console", []).append(m.text))
            page.on("pageerror", lambda e: current.setdefault("console", []).append(f"uncaught: {e}"))
            page.on("response", lambda r: r.status >= 400 and current.setdefault("status", []).append(
                f"{r.status} {r.url[len(base):] if r.url.startswith(base) else r.url}"))
            for rel in pages:
                t0 = time.perf_counter()
                current.clear()
                res = PageResult(rel)
                target = redirect_target(root / rel)
                if target is not None:  # a redirect: its target must exist (and is checked as a page itself)
                    dest = (root / rel).parent / urldefrag(target)[0]
                    if not dest.is_file():
                        res.problems.append(f"redirects to a missing page: {target}")
                    results.append(res)
                    log(f"  {rel}: redirect to {target}")
                    continue
                try:
                    page.goto(base + rel, wait_until="load", timeout=60000)
                    page.evaluate(_JS_WAIT)
                    info = page.evaluate(_JS_INSPECT, {"base": base, "maxFirstCell": max_first_cell,
                                                       "goalsExempt": rel in goals_exempt})
                    res.problems += info["problems"]
                    res.links, res.ids = info["links"], set(info["ids"])
                    if shots is not None:
                        name = rel.replace("/", "__").removesuffix(".html")
                        res.screenshot = shots / f"{name}.png"
                        page.screenshot(path=str(res.screenshot))
                        page.screenshot(path=str(shots / f"{name}.full.jpg"), full_page=True, type="jpeg",
                                        quality=70)
                    res.problems += page.evaluate(_JS_OVERFLOW)
                    res.problems += _open_dropdowns(page)
                    res.problems += [p + " (with the dropdowns open)" for p in page.evaluate(_JS_OVERFLOW)
                                     if p not in res.problems]
                except Exception as exc:  # a page that does not load or hangs is a problem, not a crash
                    res.problems.append(f"page could not be checked: {type(exc).__name__}: {str(exc)[:200]}")
                res.problems += [f"console error: {m[:200]}" for m in current.get("console", [])]
                res.problems += [f"request off the machine (blocked): {u[:120]}" for u in current.get("offsite", [])]
                res.problems += [f"request failed: {s[:160]}" for s in current.get("status", [])]
                res.seconds = time.perf_counter() - t0
                results.append(res)
                log(f"  {rel}: {len(res.problems)} problems, {res.seconds:.1f} s")

            # links and anchors between the pages
            ids = {r.path: r.ids for r in results}
            other: dict[str, list[str]] = {}
            for res in results:
                for link in sorted(set(res.links)):
                    url, frag = urldefrag(link)
                    target = unquote(urlsplit(url).path.lstrip("/")) or "index.html"
                    if target.endswith("/"):
                        target += "index.html"
                    if target in ids:
                        if frag and unquote(frag) not in ids[target]:
                            res.problems.append(f"broken anchor: {target}#{frag}")
                    elif target.endswith(".html") and target in pages:
                        continue
                    else:
                        other.setdefault(target, []).append(res.path)
            # downloads each chapter offers
            for rel in download_pages:
                res = next((r for r in results if r.path == rel), None)
                if res is None:
                    problems.append(f"{rel}: page missing (expected to offer downloads)")
                    continue
                targets = {unquote(urlsplit(urldefrag(u)[0]).path.lstrip("/")) for u in res.links}
                stem = rel.removesuffix(".html")
                for suffix in (".ipynb", ".md"):
                    want = f"_sources/{stem}{suffix}"
                    if want not in targets:
                        res.problems.append(f"no {suffix} download link (expected {want})")
                    other.setdefault(want, [])
            request = context.request
            for target, sources in sorted(other.items()):
                resp = request.get(base + target, timeout=30000)
                n_downloads += target.startswith("_sources/") or target.startswith("_downloads/")
                where = sources[0] if sources else target
                why = None
                if resp.status != 200:
                    why = f"HTTP {resp.status}"
                elif target.endswith(".ipynb"):
                    why = _check_notebook(resp.text())
                if why:
                    res = next((r for r in results if r.path == where), None)
                    msg = f"broken link: {target} ({why})"
                    (res.problems if res else problems).append(msg)
            context.close()
    finally:
        server.shutdown()
        server.server_close()
    problems = [f"{r.path}: {p}" for r in results for p in r.problems] + problems
    return SiteResult(results, problems, n_downloads, time.perf_counter() - t_start)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("site", type=Path, help="the built site, e.g. _build/html")
    ap.add_argument("--screenshots", type=Path, default=None, help="save a screenshot of each page here")
    ap.add_argument("--goals-exempt", nargs="*", default=["index.html", "genindex.html", "search.html"])
    ap.add_argument("--downloads", nargs="*", default=[], help="pages that must offer .ipynb and .md downloads")
    args = ap.parse_args(argv)
    why = unavailable_reason()
    if why:
        print(f"browser check skipped: {why}")
        return 0
    res = check_site(args.site, screenshots=args.screenshots, goals_exempt=tuple(args.goals_exempt),
                     download_pages=tuple(args.downloads))
    for p in res.problems:
        print(p)
    print(res.summary())
    return 1 if res.problems else 0


if __name__ == "__main__":
    sys.exit(main())
