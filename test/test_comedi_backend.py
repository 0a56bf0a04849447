"""
Tests of trms_afc.comedi_backend with a fake ``comedi`` module (``fake_comedi``).

Only the library is replaced (``sys.modules['comedi']``): the backend's own checks, the
calibration, the encoder words and the retries all run as on the real card.
"""

import math
import sys

from fake_comedi import FakeComedi
import pytest

from trms_afc.rig.contract import BackendError
from trms_afc.rig.comedi_backend import ComediBackend
from trms_afc.rig.comedi_backend import ComediConfig
from trms_afc.rig.hardware import HardwareParams


@pytest.fixture
def device(tmp_path):
    path = tmp_path / 'comedi0'
    path.touch()
    return str(path)


def install(monkeypatch, **kwargs) -> FakeComedi:
    """Put a fake card in place of the comedi library."""
    fake = FakeComedi(**kwargs)
    monkeypatch.setitem(sys.modules, 'comedi', fake)
    return fake


def backend_for(device: str, hardware: HardwareParams = None, **config) -> ComediBackend:
    """
    Return a (closed) backend on ``device`` with ``config`` changes.

    Without ``hardware``, with no wait for the beam at rest after open (``rest_time`` 0):
    these tests are about the card; the wait has its own (``test_backend_contract``).
    """
    hardware = hardware or HardwareParams(rest_time=0.0)
    return ComediBackend(ComediConfig(device=device, **config), hardware)


def test_a_missing_library_is_named(monkeypatch, device):
    monkeypatch.setitem(sys.modules, 'comedi', None)   # import comedi raises ImportError
    backend = backend_for(device)
    with pytest.raises(BackendError, match='comedi library missing.*python3-comedilib'):
        backend.open()
    assert not backend.is_open


def test_a_missing_device_file_is_named_and_nothing_is_touched(monkeypatch, tmp_path):
    fake = install(monkeypatch)
    missing = str(tmp_path / 'comedi7')
    with pytest.raises(BackendError, match=f'comedi device file {missing} missing'):
        backend_for(missing).open()
    assert fake.calls == []


def test_a_missing_card_is_named_and_nothing_is_touched(monkeypatch, device):
    fake = install(monkeypatch, card=False)
    with pytest.raises(BackendError, match='comedi_open.*No such device.*card is missing'):
        backend_for(device).open()
    assert not fake.touched()


@pytest.mark.parametrize('config, fake_args, reason', [
    ({}, {'board': 'pci1710'}, 'is a pci1710 .* not the expected pci1711'),
    ({'main_offset': 1.0}, {}, r'maps \+/-2.5 V to -1.5..3.5 V, outside AO range 0 \(0..5 V\)'),
    ({'ao_range': 5}, {}, 'no voltage range 5'),
    ({'tail_channel': 2}, {}, 'has 2 channels, 3 needed'),
    ({'tail_channel': 0}, {}, 'both 0'),
    ({'select_channel': 20}, {}, 'digital output subdevice 3 has 16 channels, 21 needed'),
    ({'di_subdevice': 1}, {}, 'subdevice 1 is not digital input'),
    ({'select_channel': -1, 'di_bits': 16}, {}, 'has 16 channels, 32 needed'),
])
def test_open_names_what_does_not_fit_and_touches_nothing(monkeypatch, device, config,
                                                          fake_args, reason):
    fake = install(monkeypatch, **fake_args)
    backend = backend_for(device, **config)
    with pytest.raises(BackendError, match=reason):
        backend.open()
    assert not fake.touched() and not backend.is_open
    assert fake.calls[-1][0] == 'comedi_close'


def test_open_writes_the_0_v_level_first_and_close_writes_it_last(monkeypatch, device):
    fake = install(monkeypatch)
    assert fake.motor_volts == (-2.5, -2.5), 'the card powers up at 0 V: full reverse'
    backend = backend_for(device)
    backend.open()
    writes = [args for name, args in fake.calls if name == 'comedi_data_write']
    assert [w[1] for w in writes[:2]] == [0, 1] and writes[0][4] == 2048
    assert fake.motor_volts == pytest.approx((0.0, 0.0), abs=2e-3)
    backend.write(2.0, -1.0)
    assert fake.motor_volts == pytest.approx((2.0, -1.0), abs=2e-3)
    backend.close()
    assert fake.motor_volts == pytest.approx((0.0, 0.0), abs=2e-3)
    assert fake.calls[-1][0] == 'comedi_close'
    calls = len(fake.calls)
    backend.close()
    assert len(fake.calls) == calls


def test_the_calibration_maps_motor_volts_onto_the_card(monkeypatch, device):
    fake = install(monkeypatch, offset=5.0, gain=-2.0)   # an interface on the 0..10 V range
    backend = backend_for(device, ao_range=1, main_offset=5.0, main_gain=-2.0,
                          tail_offset=5.0, tail_gain=-2.0)
    backend.open()
    backend.write(2.5, -1.0)
    assert fake.card_volts(0) == pytest.approx(0.0, abs=3e-3)
    assert fake.card_volts(1) == pytest.approx(7.0, abs=3e-3)
    assert fake.motor_volts == pytest.approx((2.5, -1.0), abs=3e-3)
    backend.safe_stop()
    assert fake.card_volts(0) == pytest.approx(5.0, abs=3e-3)


def test_multiplexed_words_unwrap_past_the_word_width(monkeypatch, device):
    fake = install(monkeypatch, wiring='split')
    fake.running = False
    backend = backend_for(device, select_channel=-1, di_bits=8)   # wraps at 256 counts
    backend.open()
    assert backend.read().pitch == 0.0   # the zero pose
    step = 0.1   # 65 counts per sample, below half a word
    for i in range(1, 16):
        x = list(fake.rig.plant.x)
        x[0], x[2] = i * step, -i * step * 0.5
        fake.rig.plant.x = tuple(x)
        reading = backend.read()
    resolution = 2.0 * math.pi / 4096
    assert reading.pitch == pytest.approx(1.5, abs=resolution)
    assert reading.yaw == pytest.approx(-0.75, abs=resolution)


def test_the_select_line_chooses_the_axis(monkeypatch, device):
    fake = install(monkeypatch)
    fake.running = False
    backend = backend_for(device)
    backend.open()
    backend.read()
    x = list(fake.rig.plant.x)
    x[0], x[2] = 0.3, -0.2
    fake.rig.plant.x = tuple(x)
    reading = backend.read()
    assert reading.pitch == pytest.approx(0.3, abs=2e-3)
    assert reading.yaw == pytest.approx(-0.2, abs=2e-3)
    selects = [args[2] for name, args in fake.calls if name == 'comedi_dio_write']
    assert selects[-2:] == [0, 1]


def test_counter_source_signs_and_zero(monkeypatch, device):
    fake = install(monkeypatch)
    fake.running = False
    hw = HardwareParams(pitch_sign=-1, pitch_zero=0.1, yaw_zero=-0.2, rest_time=0.0)
    backend = backend_for(device, hw, encoder_source='counter')
    backend.open()
    x = list(fake.rig.plant.x)
    x[0], x[2] = 0.3, 0.4
    fake.rig.plant.x = tuple(x)
    backend.read()   # the first sample is the zero pose
    x[0], x[2] = 0.5, 0.6
    fake.rig.plant.x = tuple(x)
    reading = backend.read()
    assert reading.pitch == pytest.approx(0.1 - 0.2, abs=2e-3)
    assert reading.yaw == pytest.approx(-0.2 + 0.2, abs=2e-3)
    assert not any(name == 'comedi_dio_bitfield2' for name, _ in fake.calls)


def test_io_errors_are_retried_then_raise_and_safe_stop_never_raises(monkeypatch, device):
    fake = install(monkeypatch)
    backend = backend_for(device, HardwareParams(retries=2, rest_time=0.0))
    backend.open()
    backend.write(1.0, 1.0)
    fake.fail('comedi_dio_bitfield2', 2)
    backend.read()
    assert backend.status()['retries'] == 2 and backend.status()['io_errors'] == 2
    fake.fail('comedi_dio_bitfield2', 10)
    with pytest.raises(BackendError, match='failed 3 times.*Input/output error'):
        backend.read()
    assert backend.status()['io_errors'] == 5
    fake.fail('comedi_data_write', 5)   # both channels in 2 attempts, the main in the 3rd
    backend.safe_stop()
    assert backend.status()['io_errors'] == 8
    assert fake.motor_volts == pytest.approx((1.0, 0.0), abs=2e-3), 'each channel on its own'
    backend.safe_stop()
    assert fake.motor_volts == pytest.approx((0.0, 0.0), abs=2e-3)
    fake.fail('comedi_data_write', 10)
    with pytest.raises(BackendError, match='write failed 3 times'):
        backend.write(1.0, 0.0)
