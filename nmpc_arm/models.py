"""The parameters a controller is built on: 'truth' (the plant's own), 'identified' (the committed sysid
results for that arm and plant profile) or a TOML file. The experiments default to 'identified', so the
controllers carry a real model error.

'identified' files are per plant profile (IDENTIFIED_DIRS): identified on the ideal plant in
nmpc_arm/data/ (`make identify`), on the hardware plant in nmpc_arm/data/hardware/ (`make
identify-hardware`), with the same file names. The profile is that of the true parameters
(actuator.profile.profile_of: 'hardware' when they carry a [hardware] table, as `--plant hardware` gives
them), so the controllers of a hardware-plant run get the models identified on that plant.

'identified' resolves per controller, by the model form it was designed for (MODEL_FORM_OF, issue 11).
The paper identified its controllers' models in their own form, joint by joint (sysid/decoupled.py); the
coupled controllers need the whole-arm form (gravity known and separate, sysid/mechanics.py):
- 'impedance' (<arm>_identified_impedance.toml): two-state, the paper's [10] MPC;
- 'decoupled' (<arm>_identified_decoupled.toml): four-state (the paper's MPC) and two-state-torque;
- 'coupled' (<arm>_identified.toml): everything else: the NMPCs, four-state-gff (its feed-forward needs
  the gravity model) and every '-do' variant (its observer needs the full model).
Estimators get identified parameters too, never the plant's truth: the coupled-form file, whatever the
controller, because the accelerometers sense gravity and the per-joint forms have none (their files set
gravity to 0); the motion-capture estimator uses only the geometry, the same in every file. With
'truth' or a TOML path every controller and the estimator get those parameters (ControllerModels.single).
"""

from __future__ import annotations

import importlib.resources
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ParameterError
from .params import ArmParams, load_params

MODEL_CHOICES = ("identified", "truth")
# Controllers are built from the committed sysid results (nmpc_arm/data/) unless told otherwise.
DEFAULT_MODEL = "identified"
# Where each plant profile's identified files live, inside the package, and the target that writes them.
IDENTIFIED_DIRS = {"ideal": ("data",), "hardware": ("data", "hardware")}
IDENTIFY_TARGET = {"ideal": "make identify", "hardware": "make identify-hardware"}


def _profile(true_params: ArmParams) -> str:
    from .actuator.profile import profile_of

    return profile_of(true_params)


def identified_params_path(true_params: ArmParams) -> Path | None:
    """The coupled-form file <name>_identified.toml of true_params' arm and plant profile, if present."""
    return identified_path(true_params.name, "coupled", _profile(true_params))


def _missing(arm_name: str, form: str, profile: str, where: str) -> ParameterError:
    rel = "/".join(("nmpc_arm", *IDENTIFIED_DIRS[profile], f"{arm_name}_{_FILE_SUFFIX[form]}.toml"))
    return ParameterError("model", f"identified ({form} form, {profile} profile)",
                          f"a committed {rel} (`{IDENTIFY_TARGET[profile]}`), or 'truth', or a TOML path", where)


def model_params(spec: str, true_params: ArmParams) -> tuple[ArmParams, str]:
    """The parameters the controllers are built from: 'truth' (the plant's own), 'identified' (the
    committed coupled-form sysid result for this arm and plant profile) or a TOML path. Returns
    (params, description)."""
    if spec == "truth":
        return true_params, "truth"
    if spec == "identified":
        path = identified_params_path(true_params)
        if path is None:
            raise _missing(true_params.name, "coupled", _profile(true_params), "model_params")
        return load_params(path), f"identified ({_describe(path)})"
    path = Path(spec)
    if not path.is_file():
        raise ParameterError("model", spec, f"one of {MODEL_CHOICES} or an existing TOML file", "model_params")
    return load_params(path), str(path)


MODEL_FORMS = ("coupled", "decoupled", "impedance")
# The controllers designed on a per-joint form; every other name uses the coupled form.
MODEL_FORM_OF = {"two-state": "impedance", "two-state-torque": "decoupled", "four-state": "decoupled"}
_FILE_SUFFIX = {"coupled": "identified", "decoupled": "identified_decoupled", "impedance": "identified_impedance"}


def model_form(controller: str) -> str:
    """The model form ('coupled', 'decoupled' or 'impedance') controller `controller` is built on."""
    return MODEL_FORM_OF.get(controller, "coupled")


def identified_path(arm_name: str, form: str = "coupled", profile: str = "ideal") -> Path | None:
    """The identified file <arm_name>_<suffix>.toml of a model form and plant profile (package data from
    `nmpc-arm sysid`: nmpc_arm/data/ for 'ideal', nmpc_arm/data/hardware/ for 'hardware'), if present."""
    if form not in MODEL_FORMS:
        raise ParameterError("form", form, f"one of {MODEL_FORMS}", "identified_path")
    if profile not in IDENTIFIED_DIRS:
        raise ParameterError("profile", profile, f"one of {tuple(IDENTIFIED_DIRS)}", "identified_path")
    name = f"{arm_name}_{_FILE_SUFFIX[form]}.toml"
    ref = importlib.resources.files("nmpc_arm").joinpath(*IDENTIFIED_DIRS[profile], name)
    return Path(str(ref)) if ref.is_file() else None


def _describe(path: Path) -> str:
    """A file's name, with its directory for the hardware profile's files (hardware/<name>)."""
    return f"{path.parent.name}/{path.name}" if path.parent.name == "hardware" else path.name


@dataclass(frozen=True)
class ControllerModels:
    """The parameters of each model form (form -> ArmParams; a form may be missing) and a description.
    for_controller(name) picks by model_form(name); estimator() is the coupled form."""

    by_form: dict[str, ArmParams]
    description: str
    paths: dict[str, str] = field(default_factory=dict)
    missing: dict[str, str] = field(default_factory=dict)  # form -> what to do to get it (error message)

    @staticmethod
    def single(params: ArmParams, description: str) -> ControllerModels:
        """The same parameters for every controller and the estimator (--model truth or a file)."""
        return ControllerModels({form: params for form in MODEL_FORMS}, description)

    def form(self, form: str) -> ArmParams:
        if form not in self.by_form:
            how = self.missing.get(form, "a committed identified file of that form (`make identify`)")
            raise ParameterError("model", f"'{form}' form", f"{how}; have: {sorted(self.by_form)}",
                                 "ControllerModels")
        return self.by_form[form]

    def for_controller(self, name: str) -> ArmParams:
        return self.form(model_form(name))

    def estimator(self) -> ArmParams:
        return self.form("coupled")


def identified_models(true_params: ArmParams) -> ControllerModels:
    """Every committed identified form of true_params' arm, from the directory of its plant profile
    (module docstring); ParameterError if the coupled one is missing, and (from form()) when a controller
    asks for a missing form, naming the file and the make target. On the hardware profile a per-joint form
    that has no hardware fit (an arm identified there in its coupled form only) is the one identified on
    the ideal plant, said in the description ('ideal-plant fit') and on stderr: such a controller runs on a
    model of another plant, as it would before a re-identification."""
    profile, name = _profile(true_params), true_params.name
    found = {form: p for form in MODEL_FORMS if (p := identified_path(name, form, profile)) is not None}
    if "coupled" not in found:
        raise _missing(name, "coupled", profile, "identified_models")
    if profile != "ideal":
        substitutes = {form: p for form in MODEL_FORMS
                       if form not in found and (p := identified_path(name, form, "ideal")) is not None}
        if substitutes:
            from .console import progress

            progress(f"models: no {profile}-profile fit of the {', '.join(substitutes)} form(s) of {name}; "
                     f"using the ideal-plant fit ({', '.join(p.name for p in substitutes.values())})")
        found.update(substitutes)
    names = ", ".join(_describe(p) + (" (ideal-plant fit)" if profile != "ideal" and p.parent.name != "hardware"
                                      else "") for p in found.values())
    missing = {form: _missing(name, form, profile, "ControllerModels").allowed
               for form in MODEL_FORMS if form not in found}
    return ControllerModels({form: load_params(p) for form, p in found.items()}, f"identified ({names})",
                            {form: str(p) for form, p in found.items()}, missing)


def controller_models(spec: str, true_params: ArmParams) -> ControllerModels:
    """The parameters every controller and the estimator are built from: 'identified' picks each
    controller's committed model form; 'truth' or a TOML path gives those parameters to all."""
    if spec == "identified":
        return identified_models(true_params)
    params, desc = model_params(spec, true_params)
    if getattr(params, "hardware", None) is not None:
        from .actuator.profile import with_profile

        params = with_profile(params, "ideal")  # (--model truth: the controllers get the joints, not the hardware)
    return ControllerModels.single(params, desc)


def controller_params(models: ArmParams | ControllerModels, name: str) -> ArmParams:
    """The parameters controller `name` is built from (an ArmParams is used for every controller)."""
    return models.for_controller(name) if isinstance(models, ControllerModels) else models


def estimator_params(models: ArmParams | ControllerModels) -> ArmParams:
    """The parameters the estimator is built from (an ArmParams is used as it is)."""
    return models.estimator() if isinstance(models, ControllerModels) else models


def estimator_model(params: ArmParams, profile: str = "ideal") -> ArmParams:
    """The parameters an estimator is built from, given a controller's model: the model itself, except a
    per-joint form (gravity 0, named '<arm>_identified_decoupled' or '_impedance'), whose estimator gets
    the coupled form of the same arm identified on the same plant profile (<arm>_identified.toml of
    identified_path; ParameterError naming it when it is missing): the accelerometers sense gravity, which
    the per-joint forms do not contain. The rule experiments.setup.run_trial applies (profile: its plant's)."""
    if any(params.gravity_m_s2):
        return params
    for form in ("decoupled", "impedance"):
        suffix = f"_{_FILE_SUFFIX[form]}"
        if params.name.endswith(suffix):
            arm = params.name[: -len(suffix)]
            path = identified_path(arm, "coupled", profile)
            if path is None:
                raise _missing(arm, "coupled", profile, "estimator_model")
            return load_params(path)
    return params
