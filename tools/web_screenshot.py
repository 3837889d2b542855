"""Screenshot a web page in headless Chromium after it has rendered for a while (for the docs'
picture of rerun's web viewer): Chromium's DevTools protocol over --remote-debugging-pipe (JSON
messages separated by NUL on fds 3 and 4), so no websocket library is needed.

    python tools/web_screenshot.py URL OUT.png [--wait 20] [--size 1400x900]

The page is rendered by SwiftShader (software WebGL2; no GPU needed): --use-angle=swiftshader."""

from __future__ import annotations

import argparse
import base64
import json
import os
import subprocess
import sys
import time


class Pipe:
    def __init__(self, to_chrome: int, from_chrome: int) -> None:
        self.w, self.r = to_chrome, from_chrome
        self._buf = b""
        self._id = 0

    def send(self, method: str, params: dict | None = None, session: str | None = None) -> int:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        return self._id

    def recv(self) -> dict:
        while b"\0" not in self._buf:
            chunk = os.read(self.r, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the DevTools pipe")
            self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def call(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        want = self.send(method, params, session)
        while True:
            m = self.recv()
            if m.get("id") == want:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("url")
    ap.add_argument("out")
    ap.add_argument("--wait", type=float, default=20.0, help="seconds to let the page render before the shot")
    ap.add_argument("--size", default="1400x900")
    ap.add_argument("--chromium", default="chromium")
    args = ap.parse_args()
    w, h = (int(x) for x in args.size.split("x"))
    to_r, to_w = os.pipe()  # chromium reads fd 3
    from_r, from_w = os.pipe()  # chromium writes fd 4

    def child_fds() -> None:
        # via fresh copies: dup2 onto an fd that is already 3 or 4 would keep its close-on-exec flag
        a, b = os.dup(to_r), os.dup(from_w)
        os.dup2(a, 3, inheritable=True)
        os.dup2(b, 4, inheritable=True)

    proc = subprocess.Popen([args.chromium, "--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
                             "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                             f"--window-size={w},{h}", "--remote-debugging-pipe", "about:blank"],
                            preexec_fn=child_fds, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, close_fds=False)
    os.close(to_r), os.close(from_w)
    pipe = Pipe(to_w, from_r)
    try:
        target = pipe.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = pipe.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        pipe.call("Emulation.setDeviceMetricsOverride",
                  {"width": w, "height": h, "deviceScaleFactor": 1, "mobile": False}, session)
        pipe.call("Page.enable", {}, session)
        pipe.call("Page.navigate", {"url": args.url}, session)
        time.sleep(args.wait)
        shot = pipe.call("Page.captureScreenshot", {"format": "png"}, session)
        with open(args.out, "wb") as f:
            f.write(base64.b64decode(shot["data"]))
        print(f"{args.out}: {os.path.getsize(args.out)} bytes")
    finally:
        try:
            pipe.send("Browser.close")
        except OSError:
            pass
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
    return 0


if __name__ == "__main__":
    sys.exit(main())
