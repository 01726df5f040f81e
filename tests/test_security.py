"""No file is unpickled (issue 10, deliverable 4; SECURITY.md): a scan of the packages' source.

Every call in `quav_sitl`, `firmware_bridge` and `predictor_service` is read from its syntax tree, and
these are refused: the pickle family (`pickle`, `_pickle`, `cPickle`, `dill`, `cloudpickle`, `joblib`,
`shelve`, `marshal`, `pandas.read_pickle`) imported or called; `torch.load` without
``weights_only=True``; any ``allow_pickle=`` other than ``False``; `yaml.load` without a safe loader.
Model artifacts load through safetensors and run files through ``np.load(..., allow_pickle=False)``;
tripwire tests that feed real pickles to those loaders are in `tests/test_fuzz_inputs.py`.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("quav_sitl", "firmware_bridge", "predictor_service")
UNPICKLING_MODULES = frozenset(
    {"pickle", "_pickle", "cPickle", "dill", "cloudpickle", "joblib", "shelve", "marshal"}
)
UNPICKLING_CALLS = frozenset({"read_pickle", "Unpickler"})


def _dotted(node: ast.AST) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return f"{_dotted(node.value)}.{node.attr}"
    return ""


def _is_constant(node: ast.AST | None, value: object) -> bool:
    return isinstance(node, ast.Constant) and node.value is value


def unpickling_sites(source: str, name: str = "<source>") -> list[str]:
    """Every place in `source` that could unpickle a file, as ``name:line: what``."""
    found: list[str] = []
    for node in ast.walk(ast.parse(source, name)):
        if isinstance(node, ast.Import | ast.ImportFrom):
            modules = (
                [alias.name for alias in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            )
            for module in modules:
                if module.split(".")[0] in UNPICKLING_MODULES:
                    found.append(f"{name}:{node.lineno}: imports {module}")
            if isinstance(node, ast.ImportFrom) and node.module == "torch":
                if any(alias.name == "load" for alias in node.names):  # then `load(...)` escapes the check
                    found.append(f"{name}:{node.lineno}: imports torch.load")
        if not isinstance(node, ast.Call):
            continue
        func = _dotted(node.func)
        keywords = {kw.arg: kw.value for kw in node.keywords if kw.arg is not None}
        where = f"{name}:{node.lineno}"
        if func.split(".")[0] in UNPICKLING_MODULES or func.rsplit(".", 1)[-1] in UNPICKLING_CALLS:
            found.append(f"{where}: calls {func}")
        if (func == "torch.load" or func.endswith(".torch.load")) and not _is_constant(
            keywords.get("weights_only"), True
        ):
            found.append(f"{where}: {func} without weights_only=True")
        if "allow_pickle" in keywords and not _is_constant(keywords["allow_pickle"], False):
            found.append(f"{where}: {func} with allow_pickle other than False")
        if func.endswith("yaml.load") and "SafeLoader" not in ast.unparse(
            keywords.get("Loader", ast.Constant(""))
        ):
            found.append(f"{where}: {func} without a safe loader")
    return found


def _sources() -> list[Path]:
    return sorted(path for package in PACKAGES for path in (ROOT / package).rglob("*.py"))


def test_the_scan_covers_every_package() -> None:
    sources = _sources()
    assert {path.relative_to(ROOT).parts[0] for path in sources} == set(PACKAGES)
    assert len(sources) > 30


@pytest.mark.parametrize(
    ("snippet", "what"),
    [
        ("import pickle\npickle.load(open('f', 'rb'))", "imports pickle"),
        ("from pickle import loads", "imports pickle"),
        ("import joblib", "imports joblib"),
        ("import torch\ntorch.load('m.pt')", "torch.load without weights_only=True"),
        ("import torch\ntorch.load('m.pt', weights_only=False)", "torch.load without weights_only=True"),
        ("from torch import load", "imports torch.load"),
        (
            "import numpy as np\nnp.load('r.npz', allow_pickle=True)",
            "np.load with allow_pickle other than False",
        ),
        (
            "import numpy as np\nnp.load('r.npz', allow_pickle=flag)",
            "np.load with allow_pickle other than False",
        ),
        ("import pandas as pd\npd.read_pickle('x')", "calls pd.read_pickle"),
        ("import yaml\nyaml.load(text)", "yaml.load without a safe loader"),
    ],
)
def test_the_scan_finds_each_way_to_unpickle(snippet: str, what: str) -> None:
    assert any(what in site for site in unpickling_sites(snippet)), unpickling_sites(snippet)


@pytest.mark.parametrize(
    "snippet",
    [
        "import numpy as np\nnp.load('r.npz', allow_pickle=False)",
        "import torch\ntorch.load('m.pt', weights_only=True)",
        "from safetensors.torch import load_file\nload_file('model.safetensors')",
        "import json\njson.load(open('card.json'))",
        "import yaml\nyaml.load(text, Loader=yaml.SafeLoader)",
    ],
)
def test_the_scan_passes_safe_loading(snippet: str) -> None:
    assert unpickling_sites(snippet) == []


def test_no_file_is_unpickled() -> None:
    sites = [
        site
        for path in _sources()
        for site in unpickling_sites(path.read_text(), str(path.relative_to(ROOT)))
    ]
    assert sites == []
