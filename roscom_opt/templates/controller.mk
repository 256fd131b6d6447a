# Builds the @NAME@ controller: the example loop (controller), and the same under AddressSanitizer
# and UBSan (controller-sanitize). A controller of your own links the three @NAME@_*.c files.
CC ?= cc
CFLAGS ?= -O2 -Wall -Wextra -Werror
SOURCES = @NAME@_controller.c @NAME@_functions.c @NAME@_params.c
HEADERS = @NAME@_controller.h @NAME@_functions.h

controller: main.c $(SOURCES) $(HEADERS)
	$(CC) $(CFLAGS) -o $@ main.c $(SOURCES) -lm

controller-sanitize: main.c $(SOURCES) $(HEADERS)
	$(CC) $(CFLAGS) -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -o $@ main.c $(SOURCES) -lm

sanitize: controller-sanitize

clean:
	rm -f controller controller-sanitize
.PHONY: clean sanitize
