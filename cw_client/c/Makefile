# Builds build/cw_episode and build/libcw_client.a.  `make BUILD=/some/dir` puts them elsewhere.
CC ?= cc
BUILD ?= build
# Debian's msgpack-c 4.0 installs msgpack.pc; newer msgpack-c releases name it msgpack-c.pc.
MSGPACK_PC := $(shell pkg-config --exists msgpack-c && echo msgpack-c || echo msgpack)
PKGS := libzmq $(MSGPACK_PC)
PKG_CFLAGS := $(shell pkg-config --cflags $(PKGS))
PKG_LIBS := $(shell pkg-config --libs $(PKGS))
CFLAGS ?= -O2
override CFLAGS += -std=c99 -Wall -Wextra -Werror -pedantic

all: check-deps $(BUILD)/cw_episode

check-deps:
	@command -v pkg-config >/dev/null || { echo "pkg-config not found: apt-get install pkg-config" >&2; exit 1; }
	@pkg-config --exists $(PKGS) || { echo "missing pkg-config packages $(PKGS): apt-get install libzmq3-dev libmsgpack-dev" >&2; exit 1; }

$(BUILD)/cw_client.o: cw_client.c cw_client.h | $(BUILD)
	$(CC) $(CFLAGS) $(PKG_CFLAGS) -c $< -o $@

$(BUILD)/libcw_client.a: $(BUILD)/cw_client.o
	$(AR) rcs $@ $^

$(BUILD)/cw_episode: cw_episode.c cw_client.h $(BUILD)/libcw_client.a
	$(CC) $(CFLAGS) $(PKG_CFLAGS) cw_episode.c $(BUILD)/libcw_client.a $(PKG_LIBS) -lm -o $@

$(BUILD):
	mkdir -p $@

clean:
	rm -rf $(BUILD)

.PHONY: all check-deps clean
