import logging, numpy as np
import planner.bruteforce_refine as R

orig = R.sweep


def sw(sub, *a, **k):
    out = orig(sub, *a, **k)
    if sub.sigma_layers > 0 and sub.sigma_min > 0.03:
        print(
            "fine sweep: sigma %.3f..%.3f step %.3f mm, cells %.2e, thr %.3f mm"
            % (
                sub.sigma_min * 1e3,
                (sub.sigma_min + sub.sigma_step * (sub.sigma_layers - 1)) * 1e3,
                sub.sigma_step * 1e3,
                sub.nx * sub.ny * sub.theta_steps * sub.sigma_layers,
                out["thr"] * 1e3,
            )
        )
        for r in out["records"]:
            print(
                "   rec birth %.3f death %s vanished %s boundary %s merged %s"
                % (
                    r["birth_sigma"] * 1e3,
                    None if r["death_sigma"] is None else "%.3f" % (r["death_sigma"] * 1e3),
                    r["vanished"],
                    r["boundary_death"],
                    r.get("merged_with"),
                )
            )
    return out


R.sweep = sw
exec(
    open("benchmarks/probes/random123_reference.py")
    .read()
    .replace("logging.basicConfig(level=logging.INFO", "logging.basicConfig(level=logging.WARNING")
)
