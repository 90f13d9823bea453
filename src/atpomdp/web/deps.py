"""The app's shared objects as typed FastAPI dependencies (``Annotated[..., Depends(...)]``),
so routes name what they use instead of reaching into ``app.state``."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from atpomdp.runtime import Runtime
from atpomdp.service.policies import PolicyService
from atpomdp.service.study import StudyService
from atpomdp.storage import SqlStore
from atpomdp.web.hub import SessionHub
from atpomdp.web.settings import Settings


def app_settings(request: Request) -> Settings:
    return request.app.state.settings


def app_runtime(request: Request) -> Runtime:
    return request.app.state.runtime


def app_store(request: Request) -> SqlStore:
    return request.app.state.runtime.store


def app_study(request: Request) -> StudyService:
    return request.app.state.study


def app_policies(request: Request) -> PolicyService:
    return request.app.state.policies


def app_hub(request: Request) -> SessionHub:
    return request.app.state.hub


SettingsDep = Annotated[Settings, Depends(app_settings)]
RuntimeDep = Annotated[Runtime, Depends(app_runtime)]
StoreDep = Annotated[SqlStore, Depends(app_store)]
StudyDep = Annotated[StudyService, Depends(app_study)]
HubDep = Annotated[SessionHub, Depends(app_hub)]
PoliciesDep = Annotated[PolicyService, Depends(app_policies)]
