"""``python -m memory.annotate.screenshot OUT.png``: a picture of the page on a sample demonstration, for the README.

It uses the same browser setup as the tests (:data:`CHROMIUM_ARGS`, Debian's ``chromium`` driven by Playwright):
a Hallway dataset of real expert demonstrations (length 5) is written to a temporary folder, served on a free
loopback port, and the page is photographed with the expert's pairs drawn and the cursor on the decision frame.
"""

from __future__ import annotations

import argparse
import shutil
import socket
import tempfile
import threading
import time
from pathlib import Path

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]


def serve_in_thread(root: str | Path):
    """Serve a dataset from a uvicorn thread on a free loopback port; returns ``(url, server, thread)``."""
    import uvicorn

    from memory.annotate.app import create_app
    from memory.annotate.store import AnnotationStore

    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(64)
    server = uvicorn.Server(uvicorn.Config(create_app(AnnotationStore(root)), log_level="warning"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("the annotation server did not start")
        time.sleep(0.02)
    return f"http://127.0.0.1:{sock.getsockname()[1]}", server, thread


def main(argv=None) -> int:
    """Write the screenshot; returns 0."""
    p = argparse.ArgumentParser(prog="python -m memory.annotate.screenshot", description=__doc__.splitlines()[0])
    p.add_argument("out", help="PNG file to write, e.g. docs/annotate.png")
    p.add_argument("--seed", type=int, default=2, help="env seed of the sample demonstration")
    args = p.parse_args(argv)
    from playwright.sync_api import sync_playwright

    from envs.ltmb import expert_episode
    from memory.data.writer import DatasetWriter

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "hallway-length5"
        with DatasetWriter(root, task="hallway", obs_shape=(7, 7, 3), num_actions=7, env_kwargs={"length": 5}) as w:
            for k in range(8):
                ep = expert_episode("hallway", seed=args.seed + k, env_kwargs={"length": 5})
                w.add(ep.observations, ep.actions, ep.pairs if k < 3 else None, seed=args.seed + k)
        url, server, thread = serve_in_thread(root)
        try:
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": 1500, "height": 760})
                page.goto(f"{url}/#demo=0")
                page.wait_for_function("typeof app !== 'undefined' && app.demo && app.demo.index === 0")
                decision = max(q for _, q in page.evaluate("app.demo.pairs"))
                page.wait_for_function("Array.from(document.querySelectorAll('#frames img')).slice(0, 14)"
                                       ".every(i => i.complete && i.naturalWidth > 0)")
                page.hover(f'.frame[data-t="{decision}"]')
                page.wait_for_function("document.querySelector('#large').complete")
                page.wait_for_timeout(300)
                page.screenshot(path=args.out)
                browser.close()
        finally:
            server.should_exit = True
            thread.join(10)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
