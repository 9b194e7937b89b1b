"""The "made from" rule: every command that reads two or more artefacts checks here that they belong together.

An artefact records the sha256 of each file it was made from (root attribute ``inputs``), and a routers
file the clearance (robot radius + margin) each graph was built for. Files that do not belong together
give wrong figures without an error: routers of other maps with the same ids send robots into walls
(expert SR 0.00 instead of 1.00), routers built for radius 10 let a radius-15 robot plan through gaps it
cannot pass. So every reader refuses them, naming the file and the fix, before any work starts:

- routers ↔ maps: the routers file recorded this maps file's sha256;
- routers ↔ robot footprint: every graph's clearance is the config's ``robot.radius + robot.margin``;
- rollouts / datasets ↔ maps, routers, rollouts: the sha256 each recorded for that name.

A name an artefact recorded no hash for (a file from another tool) is taken on trust.
"""

from __future__ import annotations

from stages.artefacts.io import check_made_from, open_artefact
from stages.artefacts.routers import ROUTERS
from stages.errors import GnnnavError

_TOLERANCE = 1e-9


def check_routers(routers, maps=None, config=None) -> None:
    """``routers`` was built from ``maps`` (a path) for the robot footprint of ``config`` (either may be None)."""
    with open_artefact(routers, ROUTERS) as f:
        recorded = f.attrs.get("inputs")
        clearances = sorted({float(g.attrs["clearance"]) for g in f["maps"].values() if "clearance" in g.attrs}) if "maps" in f else []
    if maps is not None:
        check_made_from(routers, recorded, maps=maps)
    if config is not None:
        want = config.robot.clearance
        wrong = [c for c in clearances if abs(c - want) > _TOLERANCE]
        if wrong:
            raise GnnnavError(f"{routers}: built for clearance {wrong[0]:g} (robot radius + margin), this config's robot needs "
                              f"{want:g} (radius {config.robot.radius:g} + margin {config.robot.margin:g}); rebuild it with "
                              "gnnnav routers build --config <this config>")


def check_inputs(config=None, *, maps=None, routers=None, rollouts=None, dataset=None, instances=None) -> None:
    """Every pair of the given artefact paths (None skipped) belongs together; see the module docstring.
    Instances must also be made for the config's robot footprint (radius and margin: they were checked
    against its clearance and spacing)."""
    from stages.artefacts.dataset import DATASET
    from stages.artefacts.instances import INSTANCES
    from stages.artefacts.rollouts import ROLLOUTS

    if instances is not None:
        with open_artefact(instances, INSTANCES) as f:
            recorded, made = f.attrs.get("inputs"), (float(f.attrs.get("radius", -1)), float(f.attrs.get("margin", -1)))
        check_made_from(instances, recorded, maps=maps)
        if config is not None and made != (config.robot.radius, config.robot.margin):
            raise GnnnavError(f"{instances}: made for robots of radius {made[0]:g} and margin {made[1]:g}, this config's have "
                              f"{config.robot.radius:g} and {config.robot.margin:g}; make them again with gnnnav instances")

    # downstream first: "not the maps that run used" says more than "these routers are of other maps"
    for path, schema, given in ((dataset, DATASET, {"maps": maps, "routers": routers, "rollouts": rollouts}),
                                (rollouts, ROLLOUTS, {"maps": maps, "routers": routers})):
        if path is not None:
            with open_artefact(path, schema) as f:
                recorded = f.attrs.get("inputs")
            check_made_from(path, recorded, **given)
    if routers is not None:
        check_routers(routers, maps, config)
