/* LD_PRELOAD shim for the tests: a listener asked to bind every interface binds the loopback.
 *
 * bind() to 0.0.0.0 becomes 127.0.0.1 and bind() to :: becomes ::1, the port unchanged; listen()
 * on a socket never bound (which the kernel would bind to every interface) first binds it to the
 * loopback. Everything else goes to the real calls unchanged. Built and used by tests/conftest.py
 * for the programs that open listeners the tests cannot configure (MPICH's Hydra, Slurm).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <netinet/in.h>
#include <string.h>
#include <sys/socket.h>

typedef int (*bind_fn)(int, const struct sockaddr *, socklen_t);
typedef int (*listen_fn)(int, int);

static bind_fn real_bind;
static listen_fn real_listen;

__attribute__((constructor)) static void find_the_real_calls(void)
{
    real_bind = (bind_fn)dlsym(RTLD_NEXT, "bind");
    real_listen = (listen_fn)dlsym(RTLD_NEXT, "listen");
}

/* Bind fd to the loopback when addr names every interface; returns 1 and sets *rc if it did. */
static int bind_loopback(int fd, const struct sockaddr *addr, socklen_t len, int *rc)
{
    if (addr == NULL)
        return 0;
    if (addr->sa_family == AF_INET && len >= sizeof(struct sockaddr_in)) {
        struct sockaddr_in in4;
        memcpy(&in4, addr, sizeof in4);
        if (in4.sin_addr.s_addr != htonl(INADDR_ANY))
            return 0;
        in4.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
        *rc = real_bind(fd, (const struct sockaddr *)&in4, sizeof in4);
        return 1;
    }
    if (addr->sa_family == AF_INET6 && len >= sizeof(struct sockaddr_in6)) {
        struct sockaddr_in6 in6;
        memcpy(&in6, addr, sizeof in6);
        if (!IN6_IS_ADDR_UNSPECIFIED(&in6.sin6_addr))
            return 0;
        in6.sin6_addr = in6addr_loopback;
        *rc = real_bind(fd, (const struct sockaddr *)&in6, sizeof in6);
        return 1;
    }
    return 0;
}

int bind(int fd, const struct sockaddr *addr, socklen_t len)
{
    int rc;
    if (real_bind == NULL) {
        errno = ENOSYS;
        return -1;
    }
    if (bind_loopback(fd, addr, len, &rc))
        return rc;
    return real_bind(fd, addr, len);
}

int listen(int fd, int backlog)
{
    struct sockaddr_storage name;
    socklen_t len = sizeof name;
    int rc;
    if (real_listen == NULL) {
        errno = ENOSYS;
        return -1;
    }
    /* Port 0 on the wildcard address: never bound. Other sockets (unix, bound) pass through. */
    if (getsockname(fd, (struct sockaddr *)&name, &len) == 0) {
        int unbound = (name.ss_family == AF_INET && ((struct sockaddr_in *)&name)->sin_port == 0) ||
                      (name.ss_family == AF_INET6 && ((struct sockaddr_in6 *)&name)->sin6_port == 0);
        if (unbound && bind_loopback(fd, (const struct sockaddr *)&name, len, &rc) && rc != 0)
            return rc;
    }
    return real_listen(fd, backlog);
}
