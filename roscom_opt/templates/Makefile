# Builds the standalone controller example against the generated @NAME@.c.
CC ?= cc
CFLAGS ?= -O2 -Wall
controller: main.c @NAME@.c @NAME@.h
	$(CC) $(CFLAGS) -o $@ main.c @NAME@.c -lm
clean:
	rm -f controller
.PHONY: clean
