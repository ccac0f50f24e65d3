"""The install works from anywhere: shipped configs found by bare name from any working directory
(editable install and wheel), every imported module declared, floors met, the wheel's contents."""

import ast
import dataclasses
import importlib.metadata
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

from jaxstruct.train.config import ConfigError, config_dir, config_to_dict, load_config, resolve_config_path

REPO = Path(__file__).resolve().parent.parent
CONFIG_NAMES = sorted(p.stem for p in (REPO / "configs").glob("*.yaml"))
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))


# ----------------------------------------------------------------------------- config lookup

def test_the_repo_ships_the_configs_the_docs_name():
    assert {"smoke", "quick_chair", "quick_chair_physics", "synthetic_chair"} <= set(CONFIG_NAMES)


@pytest.mark.parametrize("name", CONFIG_NAMES)
def test_a_bare_config_name_loads_the_same_config_from_any_directory(name, tmp_path, monkeypatch):
    from_repo_root = load_config(REPO / "configs" / f"{name}.yaml")
    monkeypatch.chdir(tmp_path)
    path = resolve_config_path(name)
    assert os.path.isabs(path) and os.path.samefile(path, Path(config_dir()) / f"{name}.yaml")
    assert load_config(path) == from_repo_root
    assert load_config(resolve_config_path(f"{name}.yaml")) == from_repo_root


def test_the_shipped_configs_are_the_repo_configs_in_a_source_checkout():
    assert os.path.samefile(config_dir(), REPO / "configs")


def test_a_physics_config_extends_its_base_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    physics = load_config(resolve_config_path("quick_chair_physics"))
    base = load_config(REPO / "configs" / "quick_chair.yaml")
    assert physics.physics.enabled and not base.physics.enabled
    assert physics.train.ema_decay == 0.99 and base.train.ema_decay == 0.0  # the recipe's parameter average
    assert (physics.data, physics.model, physics.train) == (
        base.data, dataclasses.replace(base.model, loss_weight_kldiv=0.05, box_points_backward="autodiff"),
        dataclasses.replace(base.train, ema_decay=0.99, epochs=88))
    assert (physics.sample.prior, base.sample.prior) == ("aggregate", "fitted")


def test_an_own_config_may_extend_a_shipped_one_by_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.yaml").write_text("extends: smoke\ntrain:\n  lr: 0.5\n", encoding="utf-8")
    smoke = config_to_dict(load_config(REPO / "configs" / "smoke.yaml"))
    smoke["train"]["lr"] = 0.5
    assert config_to_dict(load_config(resolve_config_path("mine.yaml"))) == smoke


def test_an_explicit_path_and_the_working_directorys_configs_come_first(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "smoke.yaml").write_text("train:\n  lr: 0.25\n", encoding="utf-8")
    (tmp_path / "own.yaml").write_text("train:\n  lr: 0.125\n", encoding="utf-8")
    assert resolve_config_path("own.yaml") == "own.yaml"
    assert load_config(resolve_config_path("own.yaml")).train.lr == 0.125
    assert resolve_config_path(str(tmp_path / "own.yaml")) == str(tmp_path / "own.yaml")
    assert resolve_config_path("smoke") == os.path.join("configs", "smoke.yaml")
    assert load_config(resolve_config_path("smoke")).train.lr == 0.25
    assert load_config(REPO / "configs" / "smoke.yaml").train.lr != 0.25  # the shipped one lost


def test_a_missing_config_name_says_where_it_was_looked_for(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as error:
        load_config(resolve_config_path("no_such_config"))
    message = str(error.value)
    assert message.startswith(os.path.join(config_dir(), "no_such_config.yaml") + ": cannot read config")
    assert "\n" not in message
    assert resolve_config_path(os.path.join("sub", "missing.yaml")) == os.path.join("sub", "missing.yaml")


# ----------------------------------------------------------------------------- dependencies

def _guarded_by_import_error(node: ast.Try) -> bool:
    names = []
    for handler in node.handlers:
        kinds = handler.type.elts if isinstance(handler.type, ast.Tuple) else [handler.type]
        names += [k.id for k in kinds if isinstance(k, ast.Name)]
    return bool({"ImportError", "ModuleNotFoundError"} & set(names))


def third_party_imports(root: Path, local: set[str]) -> set[str]:
    """Top-level module names imported under ``root`` that are neither stdlib nor in ``local``;
    imports inside ``try: ... except ImportError`` are optional and left out."""
    found = set()
    for path in root.rglob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        optional = {id(n) for t in ast.walk(tree) if isinstance(t, ast.Try) and _guarded_by_import_error(t)
                    for stmt in t.body for n in ast.walk(stmt)}
        for node in ast.walk(tree):
            if id(node) in optional:
                continue
            if isinstance(node, ast.Import):
                found |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                found.add(node.module.split(".")[0])
    return {m for m in found if m not in sys.stdlib_module_names and m not in local}


def _owners_of_file(path: Path) -> set[str]:
    return {dist.metadata["Name"] for dist in importlib.metadata.distributions()
            for f in dist.files or () if Path(dist.locate_file(f)).resolve() == path}


def distributions_of(modules: set[str]) -> dict[str, set[str]]:
    """module → the canonical names of the installed distributions that provide it (none when it
    is not installed)."""
    provided = importlib.metadata.packages_distributions()
    owners = {}
    for module in modules:
        names = set(provided.get(module, ()))
        spec = importlib.util.find_spec(module)
        if not names and spec is not None and spec.origin:
            # a top-level extension module (manifold3d): Python 3.11 infers owners from .py files only
            names = _owners_of_file(Path(spec.origin).resolve())
        owners[module] = {canonicalize_name(n) for n in names}
    return owners


def declared(*groups: list[str]) -> set[str]:
    return {canonicalize_name(Requirement(r).name) for group in groups for r in group}


DEPENDENCIES = PYPROJECT["project"]["dependencies"]
EXTRAS = PYPROJECT["project"]["optional-dependencies"]


def test_third_party_imports_are_found_by_the_scan():
    imports = third_party_imports(REPO / "jaxstruct", {"jaxstruct"})
    assert {"jax", "numpy", "yaml", "mpl_toolkits"} <= imports
    assert not {"os", "jaxstruct", "tensorboardX", "torch"} & imports  # stdlib, ours, optional


def test_every_module_jaxstruct_imports_is_a_declared_dependency_and_nothing_else_is():
    needed = distributions_of(third_party_imports(REPO / "jaxstruct", {"jaxstruct"}))
    dependencies = declared(DEPENDENCIES)
    undeclared = {m: d for m, d in needed.items() if not d & dependencies}
    assert not undeclared, f"imported by jaxstruct/ but not in [project] dependencies: {undeclared}"
    used = set().union(*needed.values())
    assert dependencies <= used, f"declared but never imported by jaxstruct/: {dependencies - used}"


def test_every_module_the_tests_import_is_declared_for_dev():
    local = {p.stem for p in (REPO / "tests").glob("*.py")} | {"jaxstruct"}
    needed = distributions_of(third_party_imports(REPO / "tests", local))
    available = declared(DEPENDENCIES, EXTRAS["dev"])
    undeclared = {m: d for m, d in needed.items() if not d & available}
    assert not undeclared, f"imported by tests/ but not in dependencies or the dev extra: {undeclared}"


def test_jaxopt_is_only_the_optional_reference_extra():
    assert "jaxopt" not in declared(DEPENDENCIES) | declared(EXTRAS["dev"])
    assert declared(EXTRAS["reference"]) == {"jaxopt"}


def test_installed_versions_meet_the_declared_floors():
    required = DEPENDENCIES + EXTRAS["dev"] + PYPROJECT["build-system"]["requires"]
    for text in required + EXTRAS["reference"]:
        requirement = Requirement(text)
        assert requirement.specifier, f"{text}: no floor"
        try:
            installed = importlib.metadata.version(requirement.name)
        except importlib.metadata.PackageNotFoundError:
            assert text not in required, f"{text}: required but not installed"
            continue  # an optional extra that is not installed
        assert Version(installed) in requirement.specifier, f"{requirement.name} {installed} does not meet {text}"


# ----------------------------------------------------------------------------- packaging

def test_every_subpackage_is_listed_for_the_wheel():
    on_disk = {".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "jaxstruct").rglob("*.py")}
    setuptools = PYPROJECT["tool"]["setuptools"]
    assert set(setuptools["packages"]) == on_disk | {"jaxstruct.configs"}, "update [tool.setuptools] packages"
    assert setuptools["package-dir"] == {"jaxstruct.configs": "configs"}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built from a copy of the sources (the checkout gets no build/ directory)."""
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(REPO / name, src / name)
    for name in ("jaxstruct", "configs"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", str(src),
                    "-w", str(out)], check=True, capture_output=True)
    (path,) = out.glob("jaxstruct-*.whl")
    return path


def test_the_wheel_ships_the_configs_data_and_licence(wheel):
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        for config in (REPO / "configs").glob("*.yaml"):
            assert archive.read(f"jaxstruct/configs/{config.name}") == config.read_bytes()
        for data in ("partnet_chair_example.json", "chair_part_semantics.txt"):
            assert archive.read(f"jaxstruct/data/{data}") == (REPO / "jaxstruct" / "data" / data).read_bytes()
        sources = {p.relative_to(REPO).as_posix() for p in (REPO / "jaxstruct").rglob("*.py")}
        assert sources <= names, f"missing from the wheel: {sorted(sources - names)}"
        info = next(n.split("/")[0] for n in names if n.endswith(".dist-info/METADATA"))
        assert archive.read(f"{info}/licenses/LICENSE") == (REPO / "LICENSE").read_bytes()
        metadata = archive.read(f"{info}/METADATA").decode()
    assert "License-Expression: MIT" in metadata.splitlines()


def test_a_wheel_install_finds_its_configs_from_any_directory(wheel, tmp_path):
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q", "--target", str(site),
                    str(wheel)], check=True, capture_output=True)
    probe = ("import json, jaxstruct.train.config as c; p = c.resolve_config_path('quick_chair_physics'); "
             "print(json.dumps([c.__file__, p, c.config_to_dict(c.load_config(p))]))")
    env = {**os.environ, "PYTHONPATH": str(site)}
    run = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, check=True, capture_output=True,
                         text=True)
    module, path, config = json.loads(run.stdout.splitlines()[-1])
    assert Path(module).is_relative_to(site)
    assert os.path.samefile(path, site / "jaxstruct" / "configs" / "quick_chair_physics.yaml")
    expected = config_to_dict(load_config(REPO / "configs" / "quick_chair_physics.yaml"))
    assert config == json.loads(json.dumps(expected))
