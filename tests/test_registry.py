"""Registry behaviour through real entry points of throwaway distributions on ``sys.path``.

Each test writes ``NAME-VERSION.dist-info/{METADATA,entry_points.txt}`` plus a module into a tmp
folder and prepends it to ``sys.path``, so ``importlib.metadata`` finds them exactly as it finds
installed plugins.
"""
from __future__ import annotations

import importlib
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from embodied_aux.losses import registry
from embodied_aux.losses.listing import main as list_main
from embodied_aux.losses.listing import rows

GOOD_MODULE = '''
from embodied_aux.losses import AuxLoss

class GoodLoss(AuxLoss):
    """A good throwaway loss."""
'''


def make_dist(site: Path, dist: str, entry_points: dict[str, str], modules: dict[str, str], version: str = "1.0") -> None:
    info = site / f"{dist.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    eps = "\n".join(f"{k} = {v}" for k, v in entry_points.items())
    (info / "entry_points.txt").write_text(f"[{registry.ENTRY_POINT_GROUP}]\n{eps}\n")
    for name, source in modules.items():
        (site / f"{name}.py").write_text(textwrap.dedent(source))


@pytest.fixture
def site(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    root = tmp_path / "site"
    root.mkdir()
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.setattr(registry, "_REGISTERED", {})
    monkeypatch.delenv(registry.AUTOLOAD_ENV, raising=False)
    yield root
    for name in [m for m in sys.modules if m.startswith("tmpplug_")]:
        del sys.modules[name]
    importlib.invalidate_caches()


def test_a_real_entry_point_loads(site: Path) -> None:
    make_dist(site, "tmp-good", {"tmp_good": "tmpplug_good:GoodLoss"}, {"tmpplug_good": GOOD_MODULE}, version="2.3")
    entry = registry.discover_losses()["tmp_good"]
    assert (entry.distribution, entry.version, entry.class_path) == ("tmp-good", "2.3", "tmpplug_good.GoodLoss")
    assert registry.get_loss_class("tmp_good").__name__ == "GoodLoss"
    assert "imitation" in registry.discover_losses()  # the real plugins are still there


def test_broken_plugins_are_reported_by_name_and_distribution_and_others_still_load(site: Path, capsys: pytest.CaptureFixture[str]) -> None:
    make_dist(site, "tmp-good", {"tmp_good": "tmpplug_good:GoodLoss"}, {"tmpplug_good": GOOD_MODULE})
    make_dist(site, "tmp-broken", {"tmp_broken": "tmpplug_broken:Loss"}, {"tmpplug_broken": "raise ImportError('needs libfoo')\n"})
    make_dist(site, "tmp-notaloss", {"tmp_notaloss": "tmpplug_notaloss:Thing"}, {"tmpplug_notaloss": "class Thing:\n    pass\n"})
    make_dist(site, "tmp-missing", {"tmp_missing": "tmpplug_nosuchmodule:Loss"}, {})
    loaded, errors = registry.load_all()
    assert "tmp_good" in loaded and "imitation" in loaded and "hindsight_traj" in loaded
    assert set(errors) == {"tmp_broken", "tmp_notaloss", "tmp_missing"}
    assert "'tmp_broken'" in str(errors["tmp_broken"]) and "'tmp-broken'" in str(errors["tmp_broken"])
    assert "needs libfoo" in str(errors["tmp_broken"])
    assert "not a subclass" in str(errors["tmp_notaloss"]) and "'tmp-notaloss'" in str(errors["tmp_notaloss"])
    assert "tmpplug_nosuchmodule" in str(errors["tmp_missing"])
    # choosing the broken plugin is fatal, with the same message
    with pytest.raises(registry.PluginError, match="tmp-broken"):
        registry.get_loss_class("tmp_broken")
    # `embodied-aux losses` lists everything, marks the broken ones, and exits 1
    assert list_main([]) == 1
    captured = capsys.readouterr()
    assert "tmp_good" in captured.out and "imitation" in captured.out and "hindsight_traj" in captured.out
    assert "BROKEN" in captured.out and "tmp-broken" in captured.out and "needs libfoo" in captured.err
    broken_rows = {r[0]: r for r in rows() if r[4]}
    assert set(broken_rows) == {"tmp_broken", "tmp_notaloss", "tmp_missing"}


def test_duplicate_name_across_distributions_is_an_error_naming_both(site: Path) -> None:
    make_dist(site, "tmp-first", {"tmp_dup": "tmpplug_first:GoodLoss"}, {"tmpplug_first": GOOD_MODULE})
    make_dist(site, "tmp-second", {"tmp_dup": "tmpplug_second:GoodLoss"}, {"tmpplug_second": GOOD_MODULE})
    with pytest.raises(registry.PluginError) as info:
        registry.discover_losses()
    message = str(info.value)
    assert "tmp_dup" in message and "tmp-first" in message and "tmp-second" in message


def test_duplicate_of_a_built_in_name_is_an_error(site: Path) -> None:
    make_dist(site, "tmp-impostor", {"imitation": "tmpplug_impostor:GoodLoss"}, {"tmpplug_impostor": GOOD_MODULE})
    with pytest.raises(registry.PluginError, match="embodied-aux-imitation.*tmp-impostor|tmp-impostor.*embodied-aux-imitation"):
        registry.discover_losses()


def test_env_var_turns_autoload_off(site: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    make_dist(site, "tmp-good", {"tmp_good": "tmpplug_good:GoodLoss"}, {"tmpplug_good": GOOD_MODULE})
    monkeypatch.setenv(registry.AUTOLOAD_ENV, "1")
    assert registry.discover_losses() == {}
    with pytest.raises(registry.PluginError, match="unknown loss 'imitation'"):
        registry.get_loss_class("imitation")
    assert list_main([]) == 0
    assert "autoloading is off" in capsys.readouterr().out
    # in-process registration still works with autoload off
    from embodied_aux_imitation import ImitationLoss

    registry.register_loss("imitation", ImitationLoss)
    assert registry.get_loss_class("imitation") is ImitationLoss


def test_unknown_name_lists_installed_ones(site: Path) -> None:
    with pytest.raises(registry.PluginError, match="installed losses: .*hindsight_traj.*imitation"):
        registry.get_loss_class("imitaton")


def test_misspelt_argument_names_the_objective() -> None:
    with pytest.raises(registry.PluginError, match="loss 'cpca'.*horizon"):
        registry.create_loss("cpca", horizn=4)
    assert registry.create_loss("cpca", horizon=8).horizon == 8


def test_cli_lists_all_fourteen_with_distributions() -> None:
    exe = Path(sys.executable).with_name("embodied-aux")
    proc = subprocess.run([str(exe), "losses"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = {line.split()[0]: line.split()[1] for line in proc.stdout.splitlines()[1:]}
    assert lines == {**{k: v for k, v in lines.items() if k not in BUILT_IN_DISTS}, **BUILT_IN_DISTS}


BUILT_IN_DISTS = {
    "imitation": "embodied-aux-imitation", "inv_dyn": "embodied-aux-dynamics", "simple_inv_dyn": "embodied-aux-dynamics",
    "fwd_dyn": "embodied-aux-dynamics", "simple_fwd_dyn": "embodied-aux-dynamics", "temp_dist": "embodied-aux-tempdist",
    "simple_temp_dist": "embodied-aux-tempdist", "cpca": "embodied-aux-cpca", "cpca_softmax": "embodied-aux-cpca",
    "hindsight_obs": "embodied-aux-hindsight", "hindsight_traj": "embodied-aux-hindsight",
    "gid": "embodied-aux-ye", "adp": "embodied-aux-ye", "pbl": "embodied-aux-ye",
}
