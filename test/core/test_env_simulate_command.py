"""`v2g simulate`: the default day runs and shows the uncontrolled overload; env strategies run."""

from v2g_ros.commands import simulate


def test_default_uncontrolled_day_shows_the_overload(capsys):
    assert simulate.main([]) == 0
    out = capsys.readouterr().out
    overload = float(out.split("transformer overload (kWh)")[1].split()[0].replace(",", ""))
    assert overload > 0
    assert "F3 degradation cost" in out


def test_zero_strategy_respects_the_transformer(capsys):
    assert simulate.main(["--strategy", "zero", "--seed", "2"]) == 0
    out = capsys.readouterr().out
    assert float(out.split("transformer overload (kWh)")[1].split()[0].replace(",", "")) == 0.0
    assert "CMDP cost" in out


def test_bad_config_is_reported(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text("time: {start_hour: 15}\n")
    assert simulate.main(["--config", str(path)]) == 2
    assert "bad.yaml" in capsys.readouterr().err


def test_unreachable_targets_are_reported(tmp_path, capsys):
    import yaml

    from v2g_ros.core.config import default_config_path

    (tmp_path / "s.csv").write_text("ev_id,eva,arrival,departure,soc_arrival,soc_departure,capacity_kwh,"
                                    "p_charge_max_kw,p_discharge_max_kw\n"
                                    "0,0,18,8,0.5,0.8,24,6,6\n1,1,21,23,0.2,0.9,60,6,6\n")
    data = yaml.safe_load(default_config_path().read_text())
    data["fleet"]["sessions_csv"] = "s.csv"
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(data))
    assert simulate.main(["--config", str(tmp_path / "c.yaml"), "--strategy", "zero"]) == 0
    assert "EV 1 cannot reach its target" in capsys.readouterr().err


def test_zero_mpc_and_flat_print_the_dso_cost_and_energy_without_solver_output(tmp_path, capsys):
    import yaml

    from v2g_ros.core.config import default_config_path

    data = yaml.safe_load(default_config_path().read_text())
    data["fleet"].update(n_ev=12, eva_sizes=[3, 3, 3, 3])
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(data))
    rows = {}
    for name in ("zero", "MPC", "FLAT", "FLAT_DEADLINE"):
        assert simulate.main(["--config", str(tmp_path / "c.yaml"), "--strategy", name]) == 0
        out = capsys.readouterr().out
        lines = out.splitlines()
        assert lines[0].split() == ["strategy", name]
        assert all("grid load by slot" in line or "  " in line for line in lines)  # only the index rows
        assert not any(word in out for word in ("Clarabel", "OSQP", "HiGHS", "CVXPY"))
        rows[name] = {line.split("  ")[0]: line.split("  ")[-1].split()[0].replace(",", "") for line in lines[:-1]}
    delivered = "EV energy delivered (battery side, kWh)"
    dso = "DSO cost (charging + degradation + load fluctuation)"
    # all bring every EV to its target: the same fleet needs about the same energy, MPC and the
    # flat-load rule at a lower cost
    for name in ("MPC", "FLAT", "FLAT_DEADLINE"):
        assert float(rows[name][delivered]) >= float(rows["zero"][delivered]) - 1e-3
        assert float(rows[name][dso]) < float(rows["zero"][dso])
