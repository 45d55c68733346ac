"""Firmware in C: the HAL header, the cffi build and `CFirmware`, the loader an `Mcu` takes."""
