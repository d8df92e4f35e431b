# The two set-up commands of the README. Each installs the Debian/Ubuntu packages the build and
# the tests need (sudo when not root), then builds with cargo.
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
# libclang-dev: nokhwa's V4L2 bindings (bindgen). libdlib-data: dlib's 68-point model, loaded
# from /usr/share/dlib. opencv-data: the Viola-Jones cascades under /usr/share/opencv4.
# libopenni2-dev: the optional OpenNI2 depth backend. xvfb, mesa, imagemagick: headless GUI
# tests and screenshots (software Vulkan/GL).
APT_PACKAGES := build-essential pkg-config libclang-dev libssl-dev libdlib-data opencv-data libopenni2-dev \
	xvfb xauth mesa-vulkan-drivers libgl1-mesa-dri libegl1 libxkbcommon-x11-0 imagemagick

.PHONY: run test system-packages

system-packages:
	@missing=""; for p in $(APT_PACKAGES); do \
		dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
		echo "installing:$$missing"; \
		$(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing; \
	fi

run: system-packages
	cargo run --

test: system-packages
	cargo test --no-fail-fast
