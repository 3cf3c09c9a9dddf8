"""The settings trials' pieces (benchmarks/trials.py): parsing, refusals, the tables."""

from __future__ import annotations

import pytest

from benchmarks import trials as T


def test_parse_variant_reads_tracking_and_training_settings():
    v = T.parse_variant("side_rows=all,n_particles=200,train.augment=8")
    assert v.tracking == {"side_rows": "all", "n_particles": 200}
    assert v.training == {"augment": 8}
    assert v.params().side_rows == "all"
    tp = v.training_params(seed=3, evaluations=20)
    assert (tp.augment, tp.seed, tp.evaluations) == (8, 3, 20)
    d = T.parse_variant("default")
    assert d.tracking == d.training == {}


@pytest.mark.parametrize(("text", "words"), [
    ("side_rows", "is not name=value"),
    ("particles=3", "TrackingParams has no 'particles'"),
    ("train.bodies=3", "TrainingParams has no 'bodies'"),
    ("side_rows=some", "side_rows must be one of"),
])
def test_parse_variant_refuses_bad_settings(text, words):
    with pytest.raises(ValueError, match=words):
        T.parse_variant(text)


def test_the_cli_refuses_held_out_protocols_and_bad_variants(tmp_path, capsys):
    out = tmp_path / "o"
    assert T.main(["--out", str(out), "--variant", "default", "--protocols", "modern"]) == 2
    assert "--protocols: modern is not a dev protocol" in capsys.readouterr().err
    assert T.main(["--out", str(out), "--variant", "n_psi=0"]) == 2
    assert "n_psi must be" in capsys.readouterr().err
    assert T.main(["--out", str(out), "--variant", "default", "--keys", "0"]) == 2
    assert "--keys must be >= 1" in capsys.readouterr().err
    assert not out.exists()


def test_trial_tables_by_hand():
    def row(p, s, v, t, x):
        return {"protocol": p, "seed": s, "variant": v, "test": t, "rms_deg": x,
                "turned_pct": 10 * x, "heading_deg": 0.0, "mpjpe_root_mm": 1.0}

    doc = {"keys": 2, "seeds": [0, 1], "variants": [{"name": "a"}, {"name": "b"}],
           "rows": [row("p", 0, "a", "t1", 1.0), row("p", 0, "a", "t2", 3.0),
                    row("p", 1, "a", "t1", 5.0), row("p", 1, "a", "t2", 7.0),
                    row("q", 0, "a", "t1", 10.0),
                    row("p", 0, "b", "t1", 2.0), row("p", 0, "b", "t2", 2.0)]}
    md = T.trial_tables(doc)
    assert "| p | 0 | a | 2.00 | 20.00 | 0.00 | 1.00 |" in md
    assert "| p | 1 | a | 6.00 | 60.00 | 0.00 | 1.00 |" in md
    assert "| p | a | 4.00 | 40.00 | 0.00 | 1.00 |" in md  # over p's four rows
    # All: each protocol and seed weighs the same: (2 + 6 + 10) / 3.
    assert "| all | a | 6.00 | 60.00 | 0.00 | 1.00 |" in md
    assert "| all | b | 2.00 | 20.00 | 0.00 | 1.00 |" in md
    assert T.trial_tables({**doc, "rows": []}) == ""
