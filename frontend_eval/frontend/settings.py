"""The paper's five ablation settings (Table I): which of outlier mask (O.M.), posterior update (P.U.) and
down-weighting (D.W.) are on."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ConfigError
from ..validation import unique_names


@dataclass(frozen=True)
class Setting:
    """One ablation: O.M. = the CNN mask is the Beta prior mean (else all ones); P.U. = the Gaussian x Beta posterior
    update runs (else depth and weights stay the prior); D.W. = tracking weights are alpha/(alpha+beta) (else
    uniform)."""

    name: str  # the short name of the command line, the unit keys and the setting column of snippets.csv
    outlier_mask: bool
    posterior_update: bool
    down_weighting: bool
    label: str  # the paper's row label (Table I)

    def __str__(self) -> str:
        return self.name


#: The five settings by short name, in the paper's row order (Table I).
SETTINGS: dict[str, Setting] = {
    s.name: s
    for s in (
        Setting("full", True, True, True, "O.M.+P.U.+D.W."),
        Setting("om_dw", True, False, True, "O.M.+D.W."),
        Setting("pu_dw", False, True, True, "P.U.+D.W."),
        Setting("om_pu", True, True, False, "O.M.+P.U."),
        Setting("none", False, False, False, "None"),
    )
}


def get_setting(name: str) -> Setting:
    """The Setting called ``name``; ConfigError naming it and the valid names otherwise."""
    if name not in SETTINGS:
        raise ConfigError(f"unknown setting {name!r} (valid: {', '.join(SETTINGS)})")
    return SETTINGS[name]


def parse_settings(spec: str) -> list[Setting]:
    """A comma-separated list of setting names -> Settings, in the order given; a repeated name is run once, with a
    UserWarning naming it."""
    names = [s.strip() for s in spec.split(",") if s.strip()]
    if not names:
        raise ConfigError("no setting given (valid: " + ", ".join(SETTINGS) + ")")
    return [get_setting(n) for n in unique_names(names, "setting", spec)]
