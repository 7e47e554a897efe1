#!/usr/bin/env python3
"""The setup and study a lab would write for a campaign of campaign.py (its campaign.json).

usage: camera_study.py CAMPAIGN_JSON OUT_DIR   (writes OUT_DIR/setup.toml, study.toml)

The setup holds the nominal material (E and alpha are fitted, so their nominal values only
give the nominal Hertz coefficient the camera's forces use), the chain, the steel wall and
the sensor (bead and disc position as campaign.json states). The study fits E (lognormal
prior, median twice off the truth) and alpha (uniform), one strike per recording with a
speed prior N(V0, 0.15 V0), and the trigger threshold as the lab knows it: a truncated
normal at the threshold with a 10 % sd.
"""
import json
import sys
from pathlib import Path

c = json.loads(Path(sys.argv[1]).read_text())
out = Path(sys.argv[2])
out.mkdir(parents=True, exist_ok=True)
m = c["material"]
name = m.get("name", "bead") if isinstance(m, dict) else "bead"
wall = c["wall"]
sensor = c["sensor"]
E, alpha, V0 = c["youngs_pa"], c["alpha"], c["V0_m_s"]
setup = f"""name = "{name}_campaign"

[[material]]
name = "{name}"
density = {c['density_kg_m3']}
youngs_modulus = {E}
poisson_ratio = {c['poisson']}

[[material]]
name = "wall"
density = 8000.0
youngs_modulus = {wall.get('youngs_pa', 193e9)}
poisson_ratio = {wall.get('poisson', 0.30)}

[[damping]]
pair = ["{name}", "{name}"]
alpha = {alpha}

[[damping]]
pair = ["{name}", "wall"]
alpha = {alpha}

[chain]
beads = {c['beads']}
radius = {c['radius_m']}
material = "{name}"

[striker]
velocity = {V0}

[wall]
material = "wall"

[sensor]
bead = {sensor.get('bead', 2)}
disc_fraction = {sensor.get('mu', 0.5)}
"""
(out / "setup.toml").write_text(setup)
thr = c["threshold_n"]
study = f"""name = "{name}_campaign"
setup = "setup.toml"
observations = "obs.csv"

[[parameter]]
target = "material.{name}.youngs_modulus"
bounds = [{E / 20}, {E * 20}]
prior = {{ distribution = "lognormal", median = {2 * E}, sigma = 1.5 }}

[[parameter]]
target = "damping.{name}.{name}.alpha"
bounds = [0.0, 1.0]
prior = {{ distribution = "uniform" }}

[recordings]
mode = "per_recording"
velocity = {{ distribution = "normal", mean = {V0}, sd = {0.15 * V0} }}
trigger_force = {{ distribution = "truncated_normal", mean = {thr}, sd = {0.1 * thr}, lower = 0.0 }}

[fit]
starts = 4
"""
(out / "study.toml").write_text(study)
