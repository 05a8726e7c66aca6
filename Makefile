# The two set-up commands of the README: `make demo` and `make test`. Everything the project needs
# is installed from here (Debian packages when run as root, then the Python environment in .venv).
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
# torch 2.13.0: a CPU build lies on this machine kind's disk; on a robot PC pip takes the CUDA build.
# A robot PC that already has its own torch can pass TORCH_SPEC="torch" to keep it.
TORCH_SPEC ?= torch==2.13.0
MEDIAPIPE_SPEC ?= mediapipe==0.10.14
# libusb: pyrealsense2 needs it at import; libosmesa6/libegl1: offscreen MuJoCo rendering.
DEB_PACKAGES := libusb-1.0-0 libosmesa6 libegl1 libgl1

.PHONY: demo test system venv clean

demo: $(VENV)/.installed
	$(PY) -m handover run

test: $(VENV)/.installed
	$(PY) -m pytest -q

system:
	@missing=""; for p in $(DEB_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = "0" ]; then \
	    echo "installing Debian packages:$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  else \
	    echo "missing Debian packages:$$missing -- run: sudo apt-get install$$missing"; exit 2; \
	  fi; \
	fi

$(VENV)/.installed: pyproject.toml Makefile | system
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q "$(TORCH_SPEC)"
	$(PY) -m pip install -q -e ".[dev]"
	# mediapipe declares jax and opencv-contrib-python, which Hands does not need and which would put
	# a second OpenCV build beside the headless one: install it alone, its real deps come from pyproject.
	$(PY) -m pip install -q --no-deps "$(MEDIAPIPE_SPEC)"
	$(PY) -c "import cv2, torch, mujoco, rtde_control, pyrealsense2, ruckig, transitions, mediapipe"
	@n=$$($(PY) -m pip list 2>/dev/null | grep -ci '^opencv'); test "$$n" = "1" || { echo "expected exactly one OpenCV build, found $$n"; exit 1; }
	touch $@

clean:
	rm -rf $(VENV) .pytest_cache
