# Builds the C example against libvopyd_client.
#
#   make -C examples/c VOPYD_LIB=DIR [O=OUT_DIR]
#
# VOPYD_LIB is the folder holding libvopyd_client.so (cargo build -p
# vopyd-client puts it in target/debug or target/release); with the library
# installed (deploy/install.sh) `pkg-config --cflags --libs vopyd_client`
# gives the same flags. stb_image (Debian libstb-dev) decodes the PNG.
VOPYD_LIB ?= ../../target/release
VOPYD_INCLUDE ?= $(dir $(lastword $(MAKEFILE_LIST)))../../include
STB_INCLUDE ?= /usr/include/stb
O ?= .
CFLAGS ?= -O2 -Wall -Wextra -Werror

$(O)/one_frame: $(dir $(lastword $(MAKEFILE_LIST)))one_frame.c
	$(CC) -std=c11 $(CFLAGS) -I$(VOPYD_INCLUDE) -isystem $(STB_INCLUDE) $< -o $@ -L$(VOPYD_LIB) -lvopyd_client -lm -Wl,-rpath,$(abspath $(VOPYD_LIB))

.PHONY: clean
clean:
	rm -f $(O)/one_frame
