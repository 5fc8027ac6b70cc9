"""The on/off switch every compiled kernel module keeps (``src/structured_light/native.py``)."""
from __future__ import annotations

import types

from src.simulate import heightfield, sensor, shading
from src.structured_light import decode
from src.structured_light.native import NativeSwitch


def test_a_switch_needs_the_kernel_and_reads_its_environment_variable(monkeypatch):
    kernel = types.ModuleType("fake_kernel")
    monkeypatch.setenv("SHINYSCAN_TEST_KERNEL", "0")
    assert not NativeSwitch(kernel, "SHINYSCAN_TEST_KERNEL").available()
    monkeypatch.setenv("SHINYSCAN_TEST_KERNEL", "1")
    switch = NativeSwitch(kernel, "SHINYSCAN_TEST_KERNEL")
    assert switch.available()
    assert switch.set(False) is True and not switch.available()
    assert switch.set(True) is False and switch.available()
    missing = NativeSwitch(None, "SHINYSCAN_TEST_KERNEL")
    missing.set(True)
    assert not missing.available()  # not built: switching on changes nothing


def test_every_kernel_module_switches_through_its_own_setter():
    for available, setter in ((decode.native_available, decode.set_native_decode),
                              (sensor.native_available, sensor.set_native_sensor),
                              (heightfield.native_available, heightfield.set_native_rays),
                              (shading.native_available, shading.set_native_shading)):
        before = setter(False)
        try:
            assert not available()
        finally:
            setter(before)
