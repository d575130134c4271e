"""Campaign files: loaded, expanded, and refused with the key and the allowed values."""

from pathlib import Path

import pytest

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation.campaign_config import load_campaign

CAMPAIGNS = Path(__file__).resolve().parents[4] / "configs" / "campaigns"


@pytest.mark.parametrize("path", sorted(CAMPAIGNS.glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_campaigns_load_and_expand(path):
    camp = load_campaign(path)
    pts = camp.points()
    assert pts and all(set(p) == {q.name for q in camp.sweep.params} for p in pts)


def _write(tmp_path, text):
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "msg"),
    [
        ('controllers = ["pid", "fast"]', "controllers: unknown 'fast'"),
        ("seeds = 0", r"seeds = 0: out of range, allowed \[1, 1e\+06\]"),
        ("colour = 1", "unknown key 'colour'"),
        (
            '[sweep]\ndesign = "grid"\n[[sweep.params]]\nname = "wind_w20_m_s"\nrange = [0, 1]',
            r"sweep.params\[0\] \(wind_w20_m_s\): a grid needs 'values'",
        ),
        (
            '[sweep]\ndesign = "lhs"\nsamples = 4\n[[sweep.params]]\nname = "gust_scale"\n'
            "values = [1.0]",
            "a latin hypercube needs 'range'",
        ),
        (
            '[[sweep.params]]\nname = "wind_w20_m_s"\nvalues = [1.0, 99.0]',
            r"wind_w20_m_s = 99.0: out of range, allowed \[0, 30\] m/s",
        ),
        ('[[sweep.params]]\nname = "wind"\nvalues = [1.0]', "sweep.params\\[0\\].name = 'wind'"),
        ("[tolerance]\nrmse_3d_m = 0", r"tolerance.rmse_3d_m = 0: out of range"),
        ('pairs = ["hmmpc-lqr"]', r"pairs\[0\] = 'hmmpc-lqr': expected 'a-b'"),
    ],
)
def test_bad_campaign_files_name_the_key(tmp_path, text, msg):
    with pytest.raises(ConfigError, match=msg):
        load_campaign(_write(tmp_path, text))


def test_a_campaign_without_a_sweep_flies_the_base_scenario(tmp_path):
    camp = load_campaign(_write(tmp_path, "seeds = 3"))
    assert camp.points() == [{}]
