"""
The driver's parameters (backend, pacing, safety, sensing, wind, rigs) and what they build.

Pure (no rclpy). Every ranged field of the groups below is a parameter, declared on its
dataclass; the builders turn parameter values into the core objects, whose own ``validate``
has the final word, and ``make_backend`` builds the rig the driver runs.
"""

import math
from typing import Dict
from typing import Mapping
from typing import Tuple

from trms_afc.base.fields import field_specs
from trms_afc.base.fields import ParamSpec
from trms_afc.base.fields import ranged_names
from trms_afc.physics import plant_file
from trms_afc.physics.plant import ANGLE_RANGES
from trms_afc.physics.plant import make_params
from trms_afc.physics.plant import PlantParams
from trms_afc.physics.plant import PRESETS
from trms_afc.physics.plant import SimulatedRig
from trms_afc.physics.sensing import SensingParams
from trms_afc.physics.wind import Gust
from trms_afc.physics.wind import Jerk
from trms_afc.physics.wind import WIND_LIVE
from trms_afc.physics.wind import WindParams
from trms_afc.rig.comedi_backend import ComediBackend
from trms_afc.rig.comedi_backend import ComediConfig
from trms_afc.rig.contract import BACKEND_NAMES
from trms_afc.rig.hardware import HardwareParams
from trms_afc.rig.serial_backend import SerialBackend
from trms_afc.rig.serial_backend import SerialConfig
from trms_afc.rig.sim_backend import SimBackend
from trms_afc.safety.driver_core import DriverSettings
from trms_afc.safety.rules import FaultLimits
from trms_afc.safety.rules import SoftLimits
from trms_afc.schema.common import defaults

# The driver's live groups: every ranged field of these dataclasses is a parameter, except
# the wind's rig constants (``physics.wind.WIND_LIVE``).
GROUPS = {  # prefix: (dataclass, field names or None for all ranged ones, read-only)
    'sensing': (SensingParams, None, False),
    'wind': (WindParams, WIND_LIVE, False),
    'gust': (Gust, None, False),
    'jerk': (Jerk, None, False),
    'fault': (FaultLimits, None, False),
    'hardware': (HardwareParams, None, True),   # real rigs: read once when the backend opens
    'serial': (SerialConfig, None, True),
    'comedi': (ComediConfig, None, True),
}


def _group_specs(prefix: str) -> Tuple[ParamSpec, ...]:
    cls, names, read_only = GROUPS[prefix]
    return field_specs(cls, prefix, names, read_only)


SOFT_LIMIT_AXES = {'pitch': ('main', 'up'), 'yaw': ('tail', 'positive')}
SOFT_LIMIT_GAP = 0.01   # [rad] least distance of a soft stop from 0


def _soft_limit_specs() -> Tuple[ParamSpec, ...]:
    specs = []
    for axis, (motor, outward) in SOFT_LIMIT_AXES.items():
        lo, hi = ANGLE_RANGES[axis]
        # Each window holds 0 (the beam's zero), so any min is below any max.
        for end, default, low, high in (('min', lo, -2.0 * math.pi, -SOFT_LIMIT_GAP),
                                        ('max', hi, SOFT_LIMIT_GAP, 2.0 * math.pi)):
            specs.append(ParamSpec(
                f'soft_limits.{axis}_{end}', float, float(default), low, high,
                description=f'{axis} soft stop [rad]: past it no {motor} voltage pushing '
                            f'further out is applied ({motor} > 0 moves {axis} {outward})'))
    return tuple(specs)


DRIVER_PARAMS = (
    ParamSpec('backend', str, 'sim', choices=BACKEND_NAMES, read_only=True,
              description='rig backend (rig.contract.BACKEND_NAMES)'),
    ParamSpec('rate_hz', float, 500.0, 10.0, 2000.0, read_only=True,
              description='stepping and joint_states publishing rate [Hz]'),
    ParamSpec('loop_priority', int, 0, 0, 99, read_only=True,
              description='SCHED_FIFO priority of the rig loop thread, e.g. 10 on a rig PC, '
                          'so floods from other processes cannot take its CPU time (0: normal '
                          'scheduling; without CAP_SYS_NICE it runs normal, diagnostics '
                          'loop_scheduling says why)'),
) + field_specs(SimulatedRig, '', ('plant_dt',), read_only=True) + (
    ParamSpec('plant_preset', str, 'paper', choices=tuple(PRESETS), read_only=True,
              description='plant parameter set (plant.PRESETS)'),
    ParamSpec('plant_file', str, '', read_only=True,
              description='plant file written by trms_identify (YAML); if set, the simulated '
                          'plant is this one instead of plant_preset'),
) + field_specs(PlantParams, '', ('u_limit',), read_only=True) + field_specs(
    SimulatedRig, '', ('seed',), read_only=True) + (
    ParamSpec('max_catch_up', float, 0.1, 1e-3, 5.0,
              description='most simulated time one late tick may catch up; the rest is '
                          'dropped and counted as a stall [s]'),
    ParamSpec('command_timeout', float, 0.1, 0.005, 10.0,
              description='watchdog: 0 V on both motors when no valid voltage_command came '
                          'for this long; commands that come back are applied again [s]'),
    ParamSpec('slew_rate', float, 100.0, 1.0, 1e5,
              description='largest change of an applied voltage; stops (watchdog, e-stop, '
                          'fault) are immediate [V/s]'),
) + _soft_limit_specs() + _group_specs('fault') + (
    ParamSpec('disturbance_rate_hz', float, 50.0, 1.0, 500.0, read_only=True,
              description='rate of wind_speed and disturbance [Hz]'),
) + tuple(spec for prefix in ('sensing', 'wind', 'gust', 'jerk', 'hardware', 'serial', 'comedi')
          for spec in _group_specs(prefix))


def _from_group(prefix: str, values, **extra):
    """Build the ``prefix`` dataclass with the ``prefix.*`` values; the core validates it."""
    cls, names, _ = GROUPS[prefix]
    names = names if names is not None else ranged_names(cls)
    built = cls(**extra, **{name: values[f'{prefix}.{name}'] for name in names})
    if hasattr(built, 'validate'):
        built.validate()
    return built


def sensing_params(values: Mapping[str, object]) -> SensingParams:
    """Build ``SensingParams`` from driver parameter values (core-validated)."""
    return _from_group('sensing', values)


def wind_params(values: Mapping[str, object]) -> WindParams:
    """Build ``WindParams`` from driver parameter values; others keep core defaults."""
    return _from_group('wind', values)


def plant_params(values: Mapping[str, object]) -> PlantParams:
    """Build ``PlantParams`` of the preset (or plant file) with the driver's voltage limit."""
    return make_params(values['plant_preset'], overrides={'u_limit': values['u_limit']},
                       base=plant_file.base(values['plant_file']))


def gust(values: Mapping[str, object], time: float) -> Gust:
    """Build a ``Gust`` starting at ``time`` [s] from the ``gust.*`` parameters."""
    return _from_group('gust', values, time=time)


def jerk(values: Mapping[str, object], time: float) -> Jerk:
    """Build a ``Jerk`` starting at ``time`` [s] from the ``jerk.*`` parameters."""
    return _from_group('jerk', values, time=time)


def soft_limits(values: Mapping[str, object]) -> SoftLimits:
    """Build the driver's ``safety.SoftLimits`` (each min below its max)."""
    return SoftLimits(**{axis: (values[f'soft_limits.{axis}_min'],
                                values[f'soft_limits.{axis}_max'])
                         for axis in SOFT_LIMIT_AXES})


def driver_settings(values: Mapping[str, object]) -> DriverSettings:
    """Build the ``safety.driver_core.DriverSettings`` of the driver's parameter values."""
    return DriverSettings(period=1.0 / values['rate_hz'], u_limit=values['u_limit'],
                          command_timeout=values['command_timeout'],
                          slew_rate=values['slew_rate'], soft_limits=soft_limits(values),
                          fault_limits=fault_limits(values))


def live_settings(values: Mapping[str, object], changes) -> Dict[str, object]:
    """
    Return the ``DriverCore.configure`` arguments of the live parameters in ``changes``.

    ``values`` are the driver's values after the change; what did not change is None.
    """
    def changed(prefix):
        return any(name.startswith(prefix) for name in changes)

    def plain(name):
        return values[name] if name in changes else None
    return dict(command_timeout=plain('command_timeout'), slew_rate=plain('slew_rate'),
                max_catch_up=plain('max_catch_up'),
                soft_limits=soft_limits(values) if changed('soft_limits.') else None,
                fault_limits=fault_limits(values) if changed('fault.') else None,
                sensing=sensing_params(values) if changed('sensing.') else None,
                wind=wind_params(values) if changed('wind.') else None)


def fault_limits(values: Mapping[str, object]) -> FaultLimits:
    """Build the driver's ``safety.FaultLimits`` from the ``fault.*`` parameters."""
    return _from_group('fault', values)


def hardware_params(values: Mapping[str, object]) -> HardwareParams:
    """Build ``hardware.HardwareParams`` (real rigs) from the ``hardware.*`` parameters."""
    return _from_group('hardware', values)


def serial_config(values: Mapping[str, object]) -> SerialConfig:
    """Build ``serial_backend.SerialConfig`` from the ``serial.*`` parameters."""
    return _from_group('serial', values)


def comedi_config(values: Mapping[str, object]) -> ComediConfig:
    """Build ``comedi_backend.ComediConfig`` from the ``comedi.*`` parameters."""
    return _from_group('comedi', values)


BACKEND_CONFIGS = {'serial': serial_config, 'comedi': comedi_config}


def check_driver(values: Mapping[str, object]) -> None:
    """Raise ValueError if the core rejects the driver's parameter values."""
    sensing_params(values)
    wind_params(values)
    plant_params(values)
    soft_limits(values)
    hardware = hardware_params(values)
    faults = fault_limits(values)
    # Taking the zero again moves an angle by up to rest_tolerance in one tick: the fault
    # check must allow that jump.
    jump = faults.jump_margin + faults.max_rate / values['rate_hz']
    if hardware.rest_tolerance >= jump:
        raise ValueError(f'hardware.rest_tolerance ({hardware.rest_tolerance:g} rad) must be '
                         'below the jump of one tick the fault check allows, fault.jump_margin '
                         f'+ fault.max_rate / rate_hz ({jump:g} rad)')
    serial_config(values)
    comedi_config(values)


SIM_ONLY_ARGS = ('plant_params', 'plant_dt', 'wind_params', 'seed', 'max_catch_up')


def _sim_args(values: Mapping[str, object]) -> Dict[str, object]:
    return dict(plant_params=plant_params(values), plant_dt=values['plant_dt'],
                wind_params=wind_params(values), sensing_params=sensing_params(values),
                seed=values['seed'], max_catch_up=values['max_catch_up'])


def _hardware_args(name: str, values, kwargs) -> Dict[str, object]:
    """
    Build the constructor arguments of a real rig from the driver's parameter values.

    Without ``values`` the schema defaults are used, with the voltage limit of a
    ``plant_params`` keyword argument if given; the other sim-only keyword arguments mean
    nothing to a real rig and are dropped.
    """
    kwargs = dict(kwargs)
    plant = kwargs.pop('plant_params', None)
    for key in SIM_ONLY_ARGS:
        kwargs.pop(key, None)
    if values is None:
        values = defaults(DRIVER_PARAMS)
        if plant is not None:
            values['u_limit'] = plant.u_limit
    args = dict(config=BACKEND_CONFIGS[name](values), hardware=hardware_params(values),
                u_limit=values['u_limit'], sensing_params=sensing_params(values))
    args.update(kwargs)
    return args


def make_backend(name: str, params: Mapping[str, object] = None, **kwargs):
    """
    Build backend ``name`` (one of ``rig.contract.BACKEND_NAMES``); it is not opened yet.

    ``params``: the driver's parameter values (``DRIVER_PARAMS`` names), from which every
    backend builds itself; ``kwargs`` override constructor arguments (for the sim:
    ``SimBackend``'s; for a real rig ``config``, ``hardware``, ``u_limit``,
    ``sensing_params``). ``make_backend('sim', plant_dt=2e-3)`` still works without params.
    """
    if name not in BACKEND_NAMES:
        raise ValueError(f'backend {name!r} unknown; choose one of {sorted(BACKEND_NAMES)}')
    if name == 'sim':
        args = _sim_args(params) if params is not None else {}
        args.update(kwargs)
        return SimBackend(**args)
    rig = {'serial': SerialBackend, 'comedi': ComediBackend}[name]
    return rig(**_hardware_args(name, params, kwargs))
