# Builds the one-Function driver (main.c) against the generated @NAME@.c; a controller is `roscom codegen --controller`.
CC ?= cc
CFLAGS ?= -O2 -Wall
controller: main.c @NAME@.c @NAME@.h
	$(CC) $(CFLAGS) -o $@ main.c @NAME@.c -lm
clean:
	rm -f controller
.PHONY: clean
