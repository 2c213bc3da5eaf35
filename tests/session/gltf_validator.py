"""The Khronos glTF-Validator (npm `gltf-validator`) run through node, for the export tests.

CI installs it with `npm install --prefix ~/.cache/tangible-rig/node gltf-validator`; when the
folder is missing this installs it there with npm (the npm registry is reachable here).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

NODE_PREFIX = Path.home() / ".cache" / "tangible-rig" / "node"
SCRIPT = (
    "const v = require('gltf-validator'); const fs = require('fs');"
    "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[1])))"
    ".then(r => console.log(JSON.stringify(r.issues)))"
    ".catch(e => { console.error(String(e)); process.exit(3); });"
)


def ensure_validator() -> Path:
    """The node_modules folder holding gltf-validator (installed if missing)."""
    modules = NODE_PREFIX / "node_modules"
    if (modules / "gltf-validator").is_dir():
        return modules
    npm = shutil.which("npm")
    if npm is None:
        raise RuntimeError("npm is not installed: apt-get install nodejs npm")
    NODE_PREFIX.mkdir(parents=True, exist_ok=True)
    subprocess.run(
        [npm, "install", "--silent", "--no-audit", "--no-fund", "--prefix", str(NODE_PREFIX),
         "gltf-validator"],
        check=True,
        timeout=300,
    )  # fmt: skip
    return modules


def validate(path: Path) -> dict:
    """The validator's `issues` object (numErrors, numWarnings, messages, ...) for a .glb."""
    modules = ensure_validator()
    env = dict(os.environ, NODE_PATH=str(modules))
    out = subprocess.run(
        ["node", "-e", SCRIPT, str(path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )
    if out.returncode != 0:
        raise RuntimeError(f"gltf-validator failed on {path}: {out.stderr.strip()}")
    return json.loads(out.stdout)
