from pipeline.stage import Output, stage


@stage("finish", upstream=("smooth", "stats"))
def finish(inputs, params) -> Output:
    z = inputs["smooth"]["z"] - inputs["stats"]["offset"][0]
    return Output(arrays={"z_centred": z.astype("float32")})
