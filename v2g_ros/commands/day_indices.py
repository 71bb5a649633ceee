"""The day's indices as `v2g bringup` prints them (the DSO's dso_result.json)."""

from __future__ import annotations


def format_indices(indices: dict) -> str:
    lines = [
        f"load variance sigma^2   {indices['load_variance_kw2']:14.1f} kW^2",
        f"F1 grid cost            {indices['F1']:14.2f}",
        f"F2 charging cost        {indices['F2']:14.2f}",
        f"F3 degradation cost     {indices['F3']:14.2f}",
        f"total F1 + F2 + F3      {indices['total_cost']:14.2f}",
        f"peak grid load          {indices['peak_load_kw']:14.1f} kW",
        f"overload energy         {indices['overload_kwh']:14.1f} kWh",
        f"raw violations          {indices['violations']:14d} (EVA, slot) proposals the safety layer projected",
    ]
    if indices.get("timed_out_slots"):
        lines.append(f"slots closed by timeout {indices['timed_out_slots']}")
    if indices.get("lost_ev_slots"):
        lines.append(f"unmetered (lost EVs)    {indices['unmetered_energy_kwh']:14.1f} kWh at their worst case, "
                     f"{indices['lost_ev_slots']} EV slots")
    if "degraded" in indices:
        lines.append(f"degraded                {indices['degraded']:14d} faults (lost processes, hung at shutdown)")
        lines += [f"  {fault['process']}: exit {fault['exit_code']}"
                  + (", restarted" if fault.get("restarted") else "")
                  + (", at shutdown" if fault.get("at_shutdown") else "") for fault in indices["faults"]]
    return "\n".join(lines)
