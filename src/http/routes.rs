//! The route table: each resource module builds its routes as [`Routes`], which mount the
//! handlers on an axum router and record every (method, path) they mount, so the router
//! and the list of its routes ([`super::mounted_routes`]) are made by the same code.

use axum::Router;
use axum::handler::Handler;
use axum::http::Method;
use axum::routing::MethodRouter;

use super::AppState;

/// Routes with the list of what they mount.
#[derive(Default)]
pub struct Routes {
    router: Router<AppState>,
    mounted: Vec<(Method, &'static str)>,
}

impl Routes {
    /// No routes.
    pub fn new() -> Self {
        Self::default()
    }

    /// Mounts `methods` at `path` (axum's path syntax, e.g. `/v1/jobs/{id}`).
    pub fn route(mut self, path: &'static str, methods: Methods) -> Self {
        self.router = Router::route(self.router, path, methods.router);
        self.mounted
            .extend(methods.methods.into_iter().map(|m| (m, path)));
        self
    }

    /// Both sets of routes.
    pub fn merge(mut self, other: Routes) -> Self {
        self.router = self.router.merge(other.router);
        self.mounted.extend(other.mounted);
        self
    }

    /// The axum router.
    pub fn into_router(self) -> Router<AppState> {
        self.router
    }

    /// Every (method, path) mounted, in mounting order.
    pub fn into_mounted(self) -> Vec<(Method, &'static str)> {
        self.mounted
    }
}

/// The handlers of one path by method, with the list of methods.
pub struct Methods {
    router: MethodRouter<AppState>,
    methods: Vec<Method>,
}

/// `GET` (and `HEAD`) answered by `handler`.
pub fn get<H: Handler<T, AppState>, T: 'static>(handler: H) -> Methods {
    Methods {
        router: axum::routing::get(handler),
        methods: vec![Method::GET],
    }
}

/// `POST` answered by `handler`.
pub fn post<H: Handler<T, AppState>, T: 'static>(handler: H) -> Methods {
    Methods {
        router: axum::routing::post(handler),
        methods: vec![Method::POST],
    }
}

impl Methods {
    /// Also `POST`.
    pub fn post<H: Handler<T, AppState>, T: 'static>(mut self, handler: H) -> Self {
        self.router = self.router.post(handler);
        self.methods.push(Method::POST);
        self
    }

    /// Also `DELETE`.
    pub fn delete<H: Handler<T, AppState>, T: 'static>(mut self, handler: H) -> Self {
        self.router = self.router.delete(handler);
        self.methods.push(Method::DELETE);
        self
    }
}
